"""`guarantees(u)` for generated modules: the bounds analysis's `GuaranteePlan` rendered as array code.

    g = spec.compile("torch").guarantees(u)   # u: (...) utility levels
    g["min"], g["max"]                         # (..., n) in LEAVES order: what `utility ≥ u` implies per leaf

The plan (`fplc.bounds.plan`) is the propagation rules of `spec.bound(y)` as straight-line code over a batch of
levels (for a non-exact plan, several rounds of them, with interval evaluation of the nodes between, and a table
of `spec.bound`'s own numbers at fixed levels, of which each level takes the row at the largest tabulated level
at or below it: `_G_LEVELS`, `_G_MIN`, `_G_MAX` and `_g_table`); this module only spells its operations in each
library. The function is vectorised and
differentiable (every `where` picks between branches that are both finite, so no NaN reaches a gradient), and it
rounds outwards: a lower bound is lowered, an upper bound raised, by the plan's margin, and a float32 result is
rounded down (a lower bound) or up (an upper one) from the float64 it was computed in.
"""

from __future__ import annotations

import math

from ..bounds.plan import MARGIN, MARGIN_FLOAT32, GuaranteePlan, guarantee_plan

# Per library: how the prelude names its operations (the prelude itself is written once, below).
_SPELLING = {
    "numpy": dict(
        where="np.where", log="np.log", exp="np.exp", maximum="np.maximum({0}, {1})", minimum="np.minimum({0}, {1})",
        clip="np.minimum(np.maximum({0}, 0.0), 1.0)", floor="np.maximum({0}, {1})", full="np.full_like({0}, {1})",
        ceil_at="np.minimum({0}, {1})", stack="np.stack({0}, axis=-1)",
    ),
    "torch": dict(
        where="torch.where", log="torch.log", exp="torch.exp", maximum="torch.maximum({0}, {1})",
        minimum="torch.minimum({0}, {1})", clip="torch.clamp({0}, 0.0, 1.0)", floor="torch.clamp({0}, min={1})",
        full="torch.full_like({0}, {1})", ceil_at="torch.clamp({0}, max={1})", stack="torch.stack({0}, dim=-1)",
    ),
    "jax": dict(
        where="jnp.where", log="jnp.log", exp="jnp.exp", maximum="jnp.maximum({0}, {1})", minimum="jnp.minimum({0}, {1})",
        clip="jnp.clip({0}, 0.0, 1.0)", floor="jnp.maximum({0}, {1})", full="jnp.full_like({0}, {1})",
        ceil_at="jnp.minimum({0}, {1})", stack="jnp.stack({0}, axis=-1)",
    ),
}

# The level: u as a float64 array (float32 where JAX has no float64), clamped to [0, MAX_UTILITY] and lowered by
# the analysis's rounding margin; the dtype to return; the margin that computing dtype needs.
_BEGIN = {
    "numpy": '''\
def _g_begin(u):
    u = np.asarray(u)
    out = np.float32 if u.dtype == np.float32 else np.float64
    y = np.minimum(np.maximum(u.astype(np.float64), 0.0), MAX_UTILITY)
    return y - np.minimum(y * 0.5, {rounding!r}), out, {margin!r}


def _g_cast(x, out, down):
    """x in dtype `out`, rounded down (a lower bound) or up, so that the cast claims nothing more."""
    if out == np.float64:
        return x
    c = x.astype(out)
    bad = c > x if down else c < x
    return np.where(bad, np.nextafter(c, np.asarray(-np.inf if down else np.inf, dtype=out)), c)
''',
    "torch": '''\
def _g_begin(u):
    u = torch.as_tensor(u)
    out = torch.float32 if u.dtype == torch.float32 else torch.float64
    y = torch.clamp(u.to(torch.float64), 0.0, MAX_UTILITY)
    return y - torch.clamp(y * 0.5, max={rounding!r}), out, {margin!r}


def _g_cast(x, out, down):
    """x in dtype `out`, rounded down (a lower bound) or up; the correction is a constant to autograd."""
    if out == torch.float64:
        return x
    c = x.to(out)
    d, exact = c.detach(), x.detach()
    bad = d.to(torch.float64) > exact if down else d.to(torch.float64) < exact
    step = torch.nextafter(d, torch.full_like(d, float("-inf") if down else float("inf"))) - d
    return c + torch.where(bad, step, torch.zeros_like(d))
''',
    "jax": '''\
def _g_begin(u):
    u = jnp.asarray(u)
    wide = jnp.result_type(float)  # float64 with jax_enable_x64, else float32
    out = jnp.float32 if u.dtype == jnp.float32 else wide
    y = jnp.clip(u.astype(wide), 0.0, MAX_UTILITY)
    margin = {margin!r} if wide == jnp.float64 else {margin32!r}
    return y - jnp.minimum(y * 0.5, {rounding!r}), out, margin


def _g_cast(x, out, down):
    """x in dtype `out`, rounded down (a lower bound) or up; the correction is a constant to autodiff."""
    if x.dtype == out:
        return x
    c = x.astype(out)
    d, exact = jax.lax.stop_gradient(c), jax.lax.stop_gradient(x)
    bad = d.astype(x.dtype) > exact if down else d.astype(x.dtype) < exact
    step = jnp.nextafter(d, jnp.full_like(d, -jnp.inf if down else jnp.inf)) - d
    return c + jnp.where(bad, step, 0.0)
''',
}

# The plan's operations (fplc.bounds.plan.OPS), each clipped to [0, 1] by the caller. A `where` never chooses
# between a finite value and a NaN or an overflow: the argument of every log is made positive first and every exp
# is capped at e^0 = 1, so gradients are finite wherever the inputs are.
_OPS = '''\
def _g_pow(T, p, n, rest):
    pos = T > 0.0
    a0 = p * {log}({where}(pos, T, 1.0))
    top = {floor_rest}
    inner = n * {exp}(a0 - top) - {exp}(rest - top)
    ok = inner > 0.0
    t = {exp}({ceil_zero})
    return {where}(pos, {where}(ok, t, 1.0), 0.0)


def _g_geo(T, n, C):
    pos = T > 0.0
    x = n * {log}({where}(pos, T, 1.0)) - C
    return {where}(pos, {exp}({ceil_x}), 0.0)


def _g_root(T, k):
    pos = T > 0.0
    return {where}(pos, {where}(pos, T, 1.0) ** (1.0 / k), 0.0)


def _g_step(T):
    return {where}(T > 0.0, 1.0, 0.0) + 0.0 * T


def _g_emph(T, k):
    pos = T > 0.0
    return {where}(pos, {where}(pos, T, 1.0) ** k, 0.0)


def _g_safe_logs(S):
    """The siblings' logs, each of a sibling at 0 taken as 0, and whether one is at 0 (or below)."""
    m = S[0]
    for s in S[1:]:
        m = {min_m_s}
    zero = m <= 0.0
    return [{log}({where}(s > 0.0, s, 1.0)) for s in S], zero


def _g_geo_dyn(T, S, least, n, C):
    logs, zero = _g_safe_logs(S)
    pos = T > 0.0
    x = n * {log}({where}(pos, T, 1.0)) - C
    for a in logs:
        x = x - a
    t = {where}(pos, {exp}({ceil_x}), 0.0)
    return {where}(zero, _g_step(T) if least else 1.0 + 0.0 * T, t)


def _g_pow_dyn(T, S, least, p, n, rest):
    logs, zero = _g_safe_logs(S)
    pos = T > 0.0
    a0 = p * {log}({where}(pos, T, 1.0))
    exps = [p * a for a in logs]
    top = {floor_rest}
    for e in exps:
        top = {max_top_e}
    inner = n * {exp}(a0 - top) - {exp}(rest - top)
    for e in exps:
        inner = inner - {exp}(e - top)
    ok = inner > 0.0
    t = {exp}({ceil_zero})
    t = {where}(pos, {where}(ok, t, 1.0), 0.0)
    return {where}(zero, _g_step(T) if least else 1.0 + 0.0 * T, t)


def _g_mean(X, p, n, log_n, C):
    """M_p (p = 0 or p < 0) of the arrays X and of constant operands whose logs sum to C (p = 0) or whose p·log
    has log-sum-exp C (p < 0), n operands in all: 0 if one is 0, else in log space (no power overflows).

    Not the numeric preludes' `_and_pow` on purpose: this one takes the constant operands folded into C, is one
    text for all three libraries, and keeps every gradient finite with `where` between finite branches, where
    `_and_pow` repairs its zero and overflow rows in place for ulp accuracy (torch and JAX have their own)."""
    logs, zero = _g_safe_logs(X)
    if p == 0.0:
        x = C
        for a in logs:
            x = x + a
        return {where}(zero, 0.0, {exp}({ceil_mean0}))
    exps = [p * a for a in logs]
    top = exps[0]
    for e in exps[1:]:
        top = {max_top_e}
    top = {floor_top_C}
    total = {exp}(C - top)
    for e in exps:
        total = total + {exp}(e - top)
    return {where}(zero, 0.0, {exp}({ceil_meanp}))
'''


# The table of a non-exact plan (`GuaranteePlan.table_levels`): row k of _G_MIN / _G_MAX holds the analysis's
# bounds at the k-th tabulated level, row 0 none (no tabulated level ≤ u). The row is picked on the level itself,
# clamped as `_g_begin` clamps it (not on y, which the rounding margin has lowered), so that a row is only used
# for a level at or above its own; a constant to autodiff (gradient 0).
_TABLE = {
    "numpy": '''\
def _g_table(u, y):
    """The tabulated bounds (min, max) at the largest tabulated level ≤ u: (..., n) each."""
    c = np.minimum(np.maximum(np.asarray(u).astype(np.float64), 0.0), MAX_UTILITY)
    k = np.searchsorted(np.asarray(_G_LEVELS), c, side="right")
    return np.asarray(_G_MIN)[k], np.asarray(_G_MAX)[k]
''',
    "torch": '''\
_G_TENSORS = {}  # device -> (levels, min rows, max rows): made once per device, not on every call


def _g_table(u, y):
    """The tabulated bounds (min, max) at the largest tabulated level ≤ u: (..., n) each."""
    c = torch.clamp(torch.as_tensor(u).detach().to(y.device, torch.float64), 0.0, MAX_UTILITY)
    tensors = _G_TENSORS.get(y.device)
    if tensors is None:
        tensors = _G_TENSORS[y.device] = tuple(torch.tensor(t, dtype=torch.float64, device=y.device)
                                               for t in (_G_LEVELS, _G_MIN, _G_MAX))
    levels, low, high = tensors
    k = torch.searchsorted(levels, c.reshape(-1).contiguous(), right=True).reshape(c.shape)
    return low[k], high[k]
''',
    "jax": '''\
def _g_table(u, y):
    """The tabulated bounds (min, max) at the largest tabulated level ≤ u: (..., n) each. In float32 (no
    jax_enable_x64) the levels are rounded up, so that a row is still never used below its level."""
    c = jax.lax.stop_gradient(jnp.clip(jnp.asarray(u).astype(y.dtype), 0.0, MAX_UTILITY))
    levels = jnp.asarray(_G_LEVELS if y.dtype == jnp.float64 else _G_LEVELS32, dtype=y.dtype)
    k = jnp.searchsorted(levels, c, side="right")
    return jnp.asarray(_G_MIN, dtype=y.dtype)[k], jnp.asarray(_G_MAX, dtype=y.dtype)[k]
''',
}


def _up32(x: float) -> float:
    """x rounded up to a float32 (a tabulated level for JAX without float64: never below the true one)."""
    import numpy as np  # only when a module is generated

    f = np.float32(x)
    return float(f) if float(f) >= x else float(np.nextafter(f, np.float32(np.inf)))


def _table_lines(plan: GuaranteePlan, target: str) -> list[str]:
    """The module constants of a plan's table, and its `_g_table` (none without a table)."""
    if not plan.table_levels:
        return []

    def rows(table) -> str:
        return "(\n" + "".join(f"    ({', '.join(map(repr, row))},),\n" for row in table) + ")"

    lines = [
        "# The analysis's own bounds (spec.bound, its branch and bound included) at the tabulated levels: row k",
        "# of _G_MIN / _G_MAX is what utility ≥ _G_LEVELS[k − 1] implies per leaf (monotone in k; min 1 and max 0",
        "# where no input reaches the level), row 0 nothing.",
        f"_G_LEVELS = ({', '.join(map(repr, plan.table_levels))},)",
    ]
    if target == "jax":
        lines.append(f"_G_LEVELS32 = ({', '.join(repr(_up32(v)) for v in plan.table_levels)},)")
    n = len(plan.leaves)
    lines += [f"_G_MIN = {rows([(0.0,) * n, *plan.table_min])}", f"_G_MAX = {rows([(1.0,) * n, *plan.table_max])}",
              "", "", *_TABLE[target].rstrip("\n").split("\n")]
    return lines


def prelude(target: str, rounding: float) -> str:
    """The helper functions every generated `guarantees` calls, for library `target`; `rounding` is the margin
    the analysis proves its bounds under (utility ≥ y − rounding)."""
    s = _SPELLING[target]
    ops = _OPS.format(
        log=s["log"], exp=s["exp"], where=s["where"],
        floor_rest=s["floor"].format("a0", "rest"),
        ceil_zero=s["ceil_at"].format("(top + " + s["log"] + "(" + s["where"] + "(ok, inner, 1.0))) / p", "0.0"),
        ceil_x=s["ceil_at"].format("x", "0.0"),
        min_m_s=s["minimum"].format("m", "s"),
        max_top_e=s["maximum"].format("top", "e"),
        floor_top_C=s["floor"].format("top", "C"),
        ceil_mean0=s["ceil_at"].format("x / n", "0.0"),
        ceil_meanp=s["ceil_at"].format("(top + " + s["log"] + "(total) - log_n) / p", "0.0"),
    )
    begin = _BEGIN[target].format(rounding=rounding, margin=MARGIN, margin32=MARGIN_FLOAT32)
    return begin + "\n\n" + ops


def _literal(value: float) -> str:
    """A float as Python source (an infinite sibling bound is written as a call: there is no name to import)."""
    return repr(value) if math.isfinite(value) else f'float("{value}")'


# One expression per operation of the plan (fplc.bounds.plan.OPS): a = argument names, P = parameter literals,
# s = the library's spelling.
_EXPRESSIONS = {
    "pow": lambda a, P, s: f"_g_pow({a[0]}, {P[0]}, {P[1]}, {P[2]})",
    "geo": lambda a, P, s: f"_g_geo({a[0]}, {P[0]}, {P[1]})",
    "least_min": lambda a, P, s: f"{s['where']}({a[0]} <= {P[0]}, {a[0]}, 1.0)",
    "greatest_min": lambda a, P, s: f"{s['where']}({a[0]} < {P[0]}, {a[0]}, 1.0)",
    "step": lambda a, P, s: f"_g_step({a[0]})",
    "affine": lambda a, P, s: f"{P[0]} * {a[0]} + {P[1]}",
    "affine_below1": lambda a, P, s: f"{s['where']}({a[0]} < 1.0, {P[0]} * {a[0]}, 1.0)",
    "root": lambda a, P, s: f"_g_root({a[0]}, {P[0]})",
    "skip_below": lambda a, P, s: f"{s['where']}({a[0]} > {P[0]}, {a[0]}, 0.0)",
    "skip_above": lambda a, P, s: f"{s['where']}({a[0]} < {P[0]}, {a[0]}, 1.0)",
    "max": lambda a, P, s: _fold(s["maximum"], a),
    "min": lambda a, P, s: _fold(s["minimum"], a),
    "least_min_dyn": lambda a, P, s: f"{s['where']}({a[0]} <= {s['ceil_at'].format(_fold(s['minimum'], a[1:]), P[0])}, {a[0]}, 1.0)",
    "greatest_min_dyn": lambda a, P, s: f"{s['where']}({a[0]} < {s['ceil_at'].format(_fold(s['minimum'], a[1:]), P[0])}, {a[0]}, 1.0)",
    "geo_dyn": lambda a, P, s: f"_g_geo_dyn({a[0]}, [{', '.join(a[1:])}], {P[0]}, {P[1]}, {P[2]})",
    "pow_dyn": lambda a, P, s: f"_g_pow_dyn({a[0]}, [{', '.join(a[1:])}], {P[0]}, {P[1]}, {P[2]}, {P[3]})",
    "mean": lambda a, P, s: (s["ceil_at"].format(_fold(s["minimum"], a), P[3]) if P[0] == _literal(-math.inf)
                             else f"_g_mean([{', '.join(a)}], {P[0]}, {P[1]}, {P[2]}, {P[3]})"),
    "offset": lambda a, P, s: f"({a[0]} + {P[0]}) / {P[1]}",
    "emph": lambda a, P, s: f"_g_emph({a[0]}, {P[0]})",
}

OPERATIONS = frozenset(_EXPRESSIONS)  # the plan operations this renderer writes code for
LIBRARIES = frozenset(_SPELLING) & frozenset(_BEGIN)  # the libraries it writes it in


def _line(step, s) -> str:
    rule = _EXPRESSIONS.get(step.op)
    if rule is None:  # a plan operation this renderer does not know: a bug, said as one
        raise NotImplementedError(f"guarantees: no code for plan operation {step.op!r}")
    expression = rule(step.args, [_literal(v) for v in step.params], s)
    return f"{step.out} = {s['clip'].format(expression)}"


def _fold(template: str, names) -> str:
    result = names[0]
    for name in names[1:]:
        result = template.format(result, name)
    return result


def guarantees_source(spec, target: str, plan: GuaranteePlan | None = None) -> list[str]:
    """The lines of a generated module's `MAX_UTILITY`, prelude and `guarantees(u)` for `spec` on `target`."""
    plan = guarantee_plan(spec) if plan is None else plan
    s = _SPELLING[target]
    begin = prelude(target, plan.rounding)
    how = ("Exact: the numbers of spec.bound(u), rounded outwards." if plan.exact else
           "A leaf is used both under ¬ and not, or reached twice: the first rounds of the propagation rules'\n"
           "    fixpoint (the siblings' ranges evaluated over the previous round's bounds), sound but possibly\n"
           "    weaker than spec.bound(u)"
           + (", each bound the stronger of theirs and spec.bound's own at the largest\n"
              "    tabulated level ≤ u (_G_LEVELS; spec.bound(u) itself at those levels)."
              if plan.table_levels else "."))
    body = ["y, out, margin = _g_begin(u)"]
    body += [_line(step, s) for step in plan.steps]
    if not plan.leaves:
        body.append("raise ValueError('this spec has no fulfillments')")
    else:
        low = s["stack"].format("[" + ", ".join(s["full"].format("y", "0.0") if v is None else v
                                                 for v in plan.lower) + "]")
        high = s["stack"].format("[" + ", ".join(s["full"].format("y", "1.0") if v is None else v
                                                  for v in plan.upper) + "]")
        if plan.table_levels:
            # Both the rounds' bounds and the table's are sound, so is the stronger of the two.
            body.append("t_low, t_high = _g_table(u, y)")
            low, high = s["maximum"].format(low, "t_low"), s["minimum"].format(high, "t_high")
        # Rounded outwards by the margin. + 0·y: a NaN level gives NaN bounds, and every bound is a function of u
        # to autograd (gradient 0 where it is constant) rather than a constant that cannot be differentiated.
        body.append("tie = 0.0 * y[..., None]")
        body.append(f"low = _g_cast({s['floor'].format(low + ' - margin', '0.0')} + tie, out, True)")
        body.append(f"high = _g_cast({s['ceil_at'].format(high + ' + margin', '1.0')} + tie, out, False)")
        body.append('return {"min": low, "max": high}')
    lines = [
        "# " + "-" * 94 + " guarantees",
        f"# The utility's largest value over [0, 1]^n{'' if plan.exact else ' (an upper bound on it)'}: a level above"
        " it is analysed at it.",
        f"MAX_UTILITY = {_literal(plan.max_utility)}",
        "",
        "",
        *begin.rstrip("\n").split("\n"),
        "",
        "",
        *(_table_lines(plan, target) + ["", ""] if plan.table_levels else []),
        "def guarantees(u):",
        '    """What `utility ≥ u` implies per leaf: u (...) -> {"min": (..., n), "max": (..., n)} in LEAVES order.',
        "",
        f"    {how} A level above MAX_UTILITY is reached by no input and is analysed",
        "    at MAX_UTILITY; float32 levels give float32 bounds, any other float64."
        + ("" if plan.exact else " A leaf's min above its max (an empty\n"
           "    interval) proves that no input reaches the level: MAX_UTILITY is only an upper bound here."),
        '    """',
        *("    " + line for line in body),
    ]
    return lines
