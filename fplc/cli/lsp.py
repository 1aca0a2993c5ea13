"""`fplc lsp`: registered in fplc.cli; its commands are defined in this module."""
