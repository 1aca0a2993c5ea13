"""Source text -> `fplc.ast.Module`. The only module that imports Lark.

The grammar (`grammar/fpl.lark`, installed as `fplc.grammar`) is LALR(1). The language is line-oriented, so
each line is parsed on its own with the grammar's `line` rule: a syntax error on one line never hides the
errors on the others, and error recovery needs no guesswork.
"""

from __future__ import annotations

import math
import sys
import unicodedata
from functools import lru_cache

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from . import ast
from .ast import Span
from .diagnostics import Diagnostics, source_lines

# Deeper trees than this are refused with a diagnostic: later passes recurse over the tree, and no real spec
# nests anywhere near this deep.
MAX_DEPTH = 200

# How the grammar's terminals read in an "expected ..." message.
_TERMINAL_NAMES = {
    "NAME": "a name",
    "NUMBER": "a number",
    "INT": "an integer",
    "SIGNED": "a number (or -inf)",
    "OFFSET": "an offset `_δ` (e.g. `]_0.1`, or `]_d` with a parameter d)",
    "AND_SYM": "`∧`",
    "AND_KW": "`and`",
    "OR_SYM": "`∨`",
    "OR_KW": "`or`",
    "NOT_SYM": "`¬`",
    "NOT_KW": "`not`",
    "LPAR": "`(`",
    "RPAR": "`)`",
    "LSQB": "`[`",
    "RSQB": "`]`",
    "COMMA": "`,`",
    "EQUAL": "`=`",
    "CIRCUMFLEX": "`^`",
    "PLUS": "`+`",
    "MINUS": "`-`",
    "STAR": "`*`",
    "SLASH": "`/`",
    "SIGNAL": "`signal`",
    "FULFILLMENT": "`fulfillment`",
    "LET": "`let`",
    "UTILITY": "`utility`",
    "PARAM": "`param`",
    "IN": "`in`",
    "$END": "the end of the line",
}

KEYWORDS = {"signal", "fulfillment", "let", "utility", "in", "and", "or", "not"}


@lru_cache(maxsize=1)
def grammar() -> Lark:
    return Lark.open_from_package(
        "fplc.grammar",
        "fpl.lark",
        start="line",
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        maybe_placeholders=True,
        cache=False,
    )


def parse(source: str, diagnostics: Diagnostics) -> ast.Module:
    """Parse a whole file. Syntax errors go to `diagnostics`; the statements that did parse are returned."""
    statements: list[ast.Statement] = []
    for number, text in enumerate(source_lines(source), start=1):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        tree = _parse_line(text, number, diagnostics)
        if tree is None or not tree.children or tree.children[0] is None:
            continue
        if _too_deep(tree, number, diagnostics):
            continue
        statement = _Builder(number, diagnostics).statement(tree.children[0])
        if isinstance(statement, _Group):
            statements.extend(statement)
        elif statement is not None:
            statements.append(statement)
    return ast.Module(tuple(statements))


# ---------------------------------------------------------------------------------------------- syntax errors
def _parse_line(text: str, number: int, diagnostics: Diagnostics) -> Tree | None:
    try:
        return grammar().parse(text)
    except UnexpectedInput as error:
        _report_syntax_error(error, text, number, diagnostics)
        return None
    except RecursionError:  # pragma: no cover - the LALR parser is iterative; kept as a last line of defence
        diagnostics.error("FPL003", Span(number, 1, number, len(text) + 1), "this line nests too deeply to parse")
        return None


def _expected(names) -> str:
    readable = sorted({_TERMINAL_NAMES.get(name, f"`{name}`") for name in names if not name.startswith("_")})
    if not readable:
        return ""
    if len(readable) > 6:
        readable = readable[:6] + ["…"]
    return "expected " + ", ".join(readable)


def _report_syntax_error(error: UnexpectedInput, text: str, number: int, diagnostics: Diagnostics) -> None:
    end = len(text) + 1
    if isinstance(error, UnexpectedEOF) or (isinstance(error, UnexpectedToken) and error.token.type == "$END"):
        expected = error.expected if isinstance(error, UnexpectedEOF) else error.accepts or error.expected
        column = len(text.rstrip()) + 1
        diagnostics.error(
            "FPL001",
            Span(number, column, number, column + 1),
            "this line ends too early",
            label=_expected(expected),
            hint=_statement_hint(text),
        )
        return
    if isinstance(error, UnexpectedCharacters):
        column = error.column
        char = text[column - 1] if 0 < column <= len(text) else "?"
        message = f"unexpected character {char!r}"
        hint = _character_hint(char) or _statement_hint(text)
        diagnostics.error(
            "FPL001",
            Span(number, column, number, column + 1),
            message,
            label=_expected(error.allowed or ()),
            hint=hint,
        )
        return
    if isinstance(error, UnexpectedToken):
        token = error.token
        column = token.column or 1
        width = max(1, len(str(token)))
        message = f"unexpected {_describe_token(token)}"
        diagnostics.error(
            "FPL001",
            Span(number, column, number, min(column + width, end + 1)),
            message,
            label=_expected(error.accepts or error.expected),
            hint=_token_hint(token, text, column) or _statement_hint(text),
        )
        return
    diagnostics.error("FPL001", Span(number, 1, number, end), "syntax error")  # pragma: no cover


def _describe_token(token: Token) -> str:
    value = str(token)
    if token.type in ("NAME",) and value in KEYWORDS:
        return f"keyword `{value}`"
    if token.type == "NAME":
        return f"name `{value}`"
    if token.type in ("NUMBER", "INT", "SIGNED"):
        return f"number `{value}`"
    return f"`{value}`"


def _character_hint(char: str) -> str:
    if char in "<>":
        return "FPL has no comparisons; express a threshold as a fulfillment, e.g. `ramp(x, lo, hi)`"
    if char == "=":
        return "`=` appears once per statement, right after the name being defined"
    if char == "~":
        return "negation is spelled `¬`, `!` or `not`"
    if char in "'\"":
        return "FPL has no strings"
    if char.isdigit() or unicodedata.category(char) == "Nd":  # ASCII digits are tokens, so this is another script's
        return (f"numbers are written with the ASCII digits 0-9; this is {unicodedata.name(char, 'a digit')} "
                "(U+%04X)" % ord(char))
    if char == "\x00" or not char.isprintable():
        return "the file contains a control or binary character; is this really an .fpl text file?"
    return ""


def _token_hint(token: Token, text: str, column: int = 0) -> str:
    value = str(token)
    after_digit = 1 < column <= len(text) + 1 and text[column - 2] in "0123456789"
    if token.type in ("NAME", "OFFSET") and after_digit and value.startswith("_"):
        digits = text[:column - 1]
        digits = digits[len(digits.rstrip("0123456789.")):]
        return f"numbers have no digit separators: write `{digits}{value[1:].strip()}`, not `{digits}{value}`"
    if token.type == "NAME" and after_digit and value[:1] in "eE" and text[:column - 1].rstrip("0123456789")[-1:] == "[":
        return "a vector size or an index is a whole number written in digits, e.g. `x[3]` (not `x[1e3]`)"
    if value == "^":
        return "a power mean's parameter follows its operator directly: `a ∧^-1 b`; emphasis is `φ^k` with k > 0"
    if token.type == "NAME" and value in ("and", "or", "not"):
        return f"`{value}` is an operator keyword and cannot name a fulfillment"
    return ""


def _statement_hint(text: str) -> str:
    first = text.split()[0] if text.split() else ""
    if first == "signal":
        return "a signal reads `signal name in [lo, hi]` or `signal name[n] in [lo, hi]`"
    if first == "fulfillment":
        return "a fulfillment reads `fulfillment name = expression`, `fulfillment name[n] = …` or `fulfillment a, b`"
    if first == "let":
        return "a let reads `let name = formula`"
    if first == "utility":
        return "the utility reads `utility = formula`, e.g. `utility = a ∧^-1 b`"
    if first in ("", "#"):
        return ""
    return "a statement starts with `signal`, `fulfillment`, `let` or `utility`"


def _too_deep(tree: Tree, number: int, diagnostics: Diagnostics) -> bool:
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            span = _meta_span(node, number)
            diagnostics.error(
                "FPL003",
                span,
                f"expression nests more than {MAX_DEPTH} levels deep",
                hint="split it into named parts with `let` (formulas) or several fulfillments",
            )
            return True
        stack.extend((child, depth + 1) for child in node.children if isinstance(child, Tree))
    return False


def _meta_span(node: Tree, number: int) -> Span:
    meta = node.meta
    if getattr(meta, "empty", True):
        return Span(number, 1, number, 2)
    return Span(number, meta.column, number, meta.end_column)


def _compact(text: str) -> str:
    return text.replace(" ", "").replace("\t", "")


def _number(text: str) -> float:
    cleaned = _compact(text)
    if cleaned.lstrip("+-") == "inf":
        return -math.inf if cleaned.startswith("-") else math.inf
    return float(cleaned)


# Sizes and indices longer than this are not converted (Python refuses int() of 4300+ digits, and no vector is
# that long): they read as this value, which the checker reports as a size or index out of range.
_LONGEST_INTEGER = 15


def _integer(text: str) -> int:
    return int(text) if len(text) <= _LONGEST_INTEGER else 10**_LONGEST_INTEGER


# The arithmetic rules of the grammar -> the operator they stand for.
_ARITHMETIC = {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "^"}


# ---------------------------------------------------------------------------------------------- tree -> AST
class _Builder:
    """Turns one line's Lark tree into an `ast` statement. Lark lines are 1; `number` is the file line."""

    def __init__(self, number: int, diagnostics: Diagnostics):
        self.number = number
        self.diagnostics = diagnostics

    def finite(self, text: str, span: Span) -> float:
        """The value of a number token; one that overflows float64 (`1e400`) is an error, not infinity. The
        spelled-out `inf` of a power mean's parameter (`∧^-inf`) is the one infinite number."""
        value = _number(text)
        if math.isinf(value) and _compact(text).lstrip("+-") != "inf":
            self.diagnostics.error(
                "FPL004", span, f"the number {_compact(text)} is too large: it does not fit a 64-bit float",
                label=f"at most about {sys.float_info.max:.4g}",
                hint="write a smaller number; for a power mean's minimum or maximum write `∧^-inf` or `∨^-inf`")
        return value

    def span(self, item) -> Span:
        if isinstance(item, Token):
            return Span(self.number, item.column, self.number, item.end_column)
        return _meta_span(item, self.number)

    # statements
    def statement(self, tree: Tree) -> ast.Statement | None:
        span = self.span(tree)
        match tree.data, tree.children:
            case "signal_decl", [name, size, lo, hi]:
                return ast.SignalDecl(self.name(name), self.size(size), self.real(lo), self.real(hi), span,
                                      self.span(name))
            case "fulfillment_decl", [*names, definition]:
                return self.fulfillments(names, definition, span)
            case "let_decl", [name, formula]:
                return ast.LetDecl(self.name(name), self.formula(formula), span, self.span(name))
            case "utility_decl", [formula]:
                return ast.UtilityDecl(self.formula(formula), span)
            case "param_decl", [name, value]:
                return ast.ParamDecl(self.name(name), self.real(value), span, self.span(name))
        raise AssertionError(f"unhandled statement {tree.data}")  # pragma: no cover

    def fulfillments(self, names: list[Tree], definition, span: Span) -> ast.Statement:
        """`fulfillment a, b[3]` (several caller-supplied ones) or `fulfillment a = expr` (one definition)."""
        expr = self.real(definition) if definition is not None else None
        if expr is not None and len(names) > 1:
            self.diagnostics.error(
                "FPL001",
                self.span(names[1]),
                "a fulfillment with a definition declares one name",
                hint="write one `fulfillment name = …` line per definition",
            )
        decls = []
        for declared in names:
            name, size = declared.children
            decls.append(ast.FulfillmentDecl(self.name(name), self.size(size), expr, span, self.span(name)))
        return decls[0] if len(decls) == 1 else _Group(tuple(decls))

    def name(self, token: Token) -> str:
        # The contextual lexer reads a keyword as a NAME where no keyword can stand (`fulfillment and`).
        if str(token) in KEYWORDS:
            self.diagnostics.error("FPL001", self.span(token), f"`{token}` is a keyword and cannot be a name",
                                   hint="choose another name")
        return str(token)

    def size(self, size: Tree | None) -> int | None:
        if size is None:
            return None
        (token,) = size.children
        return _integer(str(token))

    # real expressions
    def real(self, tree) -> ast.RealExpr:
        if isinstance(tree, Token):  # pragma: no cover - all real atoms are aliased rules
            return ast.Name(str(tree), self.span(tree))
        span = self.span(tree)
        match tree.data, tree.children:
            case "number", [token]:
                # An overflowing number here (`1e999`) is the checker's to report: as a signal range bound it is
                # an unbounded range (FPL031, with advice), elsewhere FPL004.
                return ast.Number(float(token), str(token), span)
            case "name", [token]:
                return ast.Name(str(token), span)
            case "index", [name, index]:
                return ast.Index(str(name), _integer(str(index)), span, self.span(index))
            case "call", [name, *args]:
                return ast.Call(str(name), tuple(self.real(a) for a in args if a is not None), span, self.span(name))
            case "neg", [operand]:
                return ast.Unary("-", self.real(operand), span)
            case "unary", [operand, *_]:  # unary plus
                return self.real(operand)
            case kind, [left, right] if kind in _ARITHMETIC:
                return ast.Binary(_ARITHMETIC[kind], self.real(left), self.real(right), span)
        raise AssertionError(f"unhandled real expression {tree.data}")  # pragma: no cover

    # formulas
    def formula(self, tree) -> ast.Formula:
        span = self.span(tree)
        match tree.data, tree.children:
            case "ref", [token]:
                return ast.Ref(str(token), span)
            case "element", [name, index]:
                return ast.Element(str(name), _integer(str(index)), span, self.span(index))
            case "constant", [token]:
                return ast.Constant(self.finite(str(token), span), str(token), span)
            case "negate", [_, operand]:
                return ast.Not(self.formula(operand), span)
            case "emphasize", [operand, exponent]:
                return self.emphasis(operand, exponent, span)
            case "offset", [operand, delta]:
                text = _compact(str(delta)[1:])
                if text[:1].isalpha() or text[:1] == "_":  # `]_d`: a parameter's name
                    return ast.Offset(self.formula(operand), math.nan, text, span, self.span(delta), text)
                return ast.Offset(self.formula(operand), self.finite(text, self.span(delta)), text, span,
                                  self.span(delta))
            case ("and_call" | "or_call") as kind, [op, *operands]:
                p, p_text, p_param = self.param(op)
                return ast.PowerMean("and" if kind == "and_call" else "or", p, p_text,
                                     tuple(self.formula(o) for o in operands), "call", span, (self.span(op),), p_param)
            case ("and_chain" | "or_chain") as kind, children:
                return self.chain(kind, children, span)
        raise AssertionError(f"unhandled formula {tree.data}")  # pragma: no cover

    def emphasis(self, operand: Tree, exponent: Tree, span: Span) -> ast.Emphasis:
        """`φ^k`, `φ^k1^k2` (right to left: a^2^3 = a^(2^3)) or `φ^name` (a parameter, on its own)."""
        powers = [_compact(str(t)) for t in exponent.children]
        k_span = self.span(exponent)
        names = [t for t in exponent.children if t.type == "NAME"]
        if names:
            if len(powers) > 1:
                self.diagnostics.error(
                    "FPL001", self.span(names[0]), "a parameter is an emphasis exponent on its own",
                    label="`φ^k` takes one number or one parameter here",
                    hint=f"declare the whole exponent as a parameter, e.g. `param k = {'^'.join(powers)}`, "
                    "and write `φ^k`")
            return ast.Emphasis(self.formula(operand), math.nan, powers[0] if len(powers) == 1 else
                                "^".join(powers), span, k_span, str(names[0]))
        values = [self.finite(t, k_span) for t in powers]
        k = values[-1]
        for base in reversed(values[:-1]):  # right to left: a^2^3 = a^(2^3)
            try:
                k = base**k
            except (OverflowError, ZeroDivisionError):
                k = math.inf  # the checker reports k = inf as not finite (FPL103)
            if isinstance(k, complex):  # a negative base to a fractional power: no real k
                k = math.nan
        return ast.Emphasis(self.formula(operand), k, "^".join(powers), span, k_span)

    def chain(self, kind: str, children: list, span: Span) -> ast.PowerMean:
        """`a ∧^p b ∧^p c`: one power mean over the operands; every operator in the chain has the same p."""
        operands = [self.formula(c) for c in children[0::2]]
        ops = children[1::2]
        params = [self.param(op) for op in ops]
        # Two parameters are different p's even when their defaults agree: a run may set one of them.
        if len({p if name is None else name for p, _, name in params}) > 1:
            self.mixed_chain(kind, operands, ops, params)
        p, p_text, p_param = params[0]
        return ast.PowerMean("and" if kind == "and_chain" else "or", p, p_text, tuple(operands), "infix", span,
                             tuple(self.span(op) for op in ops), p_param)

    def param(self, op: Tree) -> tuple[float, str, str | None]:
        """(p, its text, the parameter's name when p is one) of a power-mean operator."""
        _, param = op.children
        if param is None:
            return 0.0, "", None
        text = _compact(str(param))
        if param.type == "NAME":
            return math.nan, text, text
        return self.finite(text, self.span(param)), text, None

    def mixed_chain(self, kind, operands, ops, params) -> None:
        symbol = "∧" if kind == "and_chain" else "∨"
        spelled = [f"{symbol}^{t}" if t else symbol for _, t, _ in params]
        first, second = self.span(ops[0]), self.span(ops[1])
        names = [_short(o) for o in operands[:3]]
        suggestions = []
        if len(operands) == 3:
            a, b, c = names
            suggestions = [f"`({a} {spelled[0]} {b}) {spelled[1]} {c}`", f"`{a} {spelled[0]} ({b} {spelled[1]} {c})`"]
        self.diagnostics.error(
            "FPL101",
            Span.merge(first, second),
            f"this chain mixes {spelled[0]} and {spelled[1]}",
            label="the power mean is not associative, so the grouping changes the value",
            hint=("add parentheses: " + " or ".join(suggestions))
            if suggestions
            else "add parentheses to say which operands each power mean takes",
        )


def _short(formula: ast.Formula) -> str:
    match formula:
        case ast.Ref(id=name):
            return name
        case ast.Element(id=name, index=index):
            return f"{name}[{index}]"
        case ast.Constant(text=text):
            return text
    return "…"


class _Group(tuple):
    """`fulfillment a, b` declares several names in one statement; `parse` flattens it."""

    def __new__(cls, decls):
        return super().__new__(cls, decls)
