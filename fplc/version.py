"""The package version, in a module of its own: the root package and the code generator both need it, and
`fplc.backends` importing the root for it closed a loop (spec -> backends -> fplc -> spec)."""

__version__ = "0.1.0"
