"""`guarantees(u)` for generated modules: the bounds analysis's `GuaranteePlan` rendered as array code.

    g = spec.compile("torch").guarantees(u)   # u: (...) utility levels
    g["min"], g["max"]                         # (..., n) in LEAVES order: what `utility ≥ u` implies per leaf

The plan (`fplc.bounds.plan`) is the propagation rules of `spec.bound(y)` as straight-line code over a batch of
levels; this module only spells its dozen operations in each library. The function is vectorised and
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
'''


def prelude(target: str, rounding: float) -> str:
    """The helper functions every generated `guarantees` calls, for library `target`; `rounding` is the margin
    the analysis proves its bounds under (utility ≥ y − rounding)."""
    s = _SPELLING[target]
    ops = _OPS.format(
        log=s["log"], exp=s["exp"], where=s["where"],
        floor_rest=s["floor"].format("a0", "rest"),
        ceil_zero=s["ceil_at"].format("(top + " + s["log"] + "(" + s["where"] + "(ok, inner, 1.0))) / p", "0.0"),
        ceil_x=s["ceil_at"].format("x", "0.0"),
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
           "A leaf is used both under ¬ and not, or reached twice: the propagation rules' first round, sound\n"
           "    but possibly weaker than spec.bound(u).")
    body = ["y, out, margin = _g_begin(u)"]
    body += [_line(step, s) for step in plan.steps]
    lows = [s["full"].format("y", "0.0") if v is None else s["floor"].format(f"{v} - margin", "0.0")
            for v in plan.lower]
    highs = [s["full"].format("y", "1.0") if v is None else s["ceil_at"].format(f"{v} + margin", "1.0")
             for v in plan.upper]
    if not lows:
        body.append("raise ValueError('this spec has no fulfillments')")
    else:
        # + 0·y: a NaN level gives NaN bounds, and every bound is a function of u to autograd (gradient 0 where
        # it is constant) rather than a constant that cannot be differentiated.
        body.append("tie = 0.0 * y[..., None]")
        body.append(f"low = _g_cast({s['stack'].format('[' + ', '.join(lows) + ']')} + tie, out, True)")
        body.append(f"high = _g_cast({s['stack'].format('[' + ', '.join(highs) + ']')} + tie, out, False)")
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
