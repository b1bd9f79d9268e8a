"""The single-pose DLS path as generated straight-line Python (used when numba is absent).

For one chain: its forward kinematics, geometric Jacobian and the damped normal-equation solve
(Cholesky, unrolled) emitted as Python over floats, constant transforms folded in, zero and unit
factors dropped, no loops and no arrays inside an iteration (numpy's per-call overhead on 6×7
arrays would dominate). `compile_chain` returns (fk, fk_jac, solve, advance).
"""

from __future__ import annotations

import math

from services.kinematics.urdf import ZChain

Term = float | str
"""A generated expression: a constant folded in, or the text of a Python expression."""


class _Emitter:
    """Straight-line code over scalars that are either float constants or variable names."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.n = 0

    def var(self, expr: Term) -> Term:
        if isinstance(expr, float) or expr.isidentifier():
            return expr
        self.n += 1
        name = f"t{self.n}"
        self.lines.append(f"    {name} = {expr}")
        return name

    @staticmethod
    def mul(a, b):
        if isinstance(a, float) and isinstance(b, float):
            return a * b
        if isinstance(a, float):
            a, b = b, a
        if isinstance(b, float):
            if b == 0.0:
                return 0.0
            if b == 1.0:
                return a
            if b == -1.0:
                return f"(-{a})"
            return f"{a}*{b!r}"
        return f"{a}*{b}"

    @staticmethod
    def add(*terms):
        const = 0.0
        parts: list[str] = []
        for t in terms:
            if isinstance(t, float):
                const += t
            else:
                parts.append(t)
        if not parts:
            return const
        if const != 0.0:
            parts.append(repr(const))
        return "(" + " + ".join(parts) + ")"

    def sub(self, a, b):
        return self.add(a, self.mul(b, -1.0))


def _emit_chain(em: _Emitter, z: ZChain, jacobian: bool, m: int):
    """FK (and Jacobian) of `z`; names of p (3), R (9 row-major), J (m rows × dof, row-major)."""
    rot: list[list[Term]] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    pos: list[Term] = [0.0, 0.0, 0.0]
    joint_pos: list[list[Term]] = []
    joint_axis: list[list[Term]] = []

    def compose(rot, pos, t):
        # (rot, pos) · t for a constant 4×4 t
        new_rot = [
            [
                em.var(em.add(*(em.mul(rot[i][k], float(t[k, j])) for k in range(3))))
                for j in range(3)
            ]
            for i in range(3)
        ]
        new_pos = [
            em.var(em.add(pos[i], *(em.mul(rot[i][k], float(t[k, 3])) for k in range(3))))
            for i in range(3)
        ]
        return new_rot, new_pos

    for i, (origin, prismatic) in enumerate(zip(z.origins, z.prismatic)):
        rot, pos = compose(rot, pos, origin)
        axis = [rot[r][2] for r in range(3)]
        if prismatic:
            pos = [em.var(em.add(pos[r], em.mul(axis[r], f"q{i}"))) for r in range(3)]
        else:
            em.lines.append(f"    c{i} = cos(q{i}); s{i} = sin(q{i})")
            c, s = f"c{i}", f"s{i}"
            col0 = [em.var(em.add(em.mul(rot[r][0], c), em.mul(rot[r][1], s))) for r in range(3)]
            col1 = [em.var(em.sub(em.mul(rot[r][1], c), em.mul(rot[r][0], s))) for r in range(3)]
            rot = [[col0[r], col1[r], rot[r][2]] for r in range(3)]
        joint_pos.append(pos)
        joint_axis.append(axis)
    rot, pos = compose(rot, pos, z.tip)
    flat_rot = [rot[i][j] for i in range(3) for j in range(3)]
    if not jacobian:
        return pos, flat_rot, None
    n = len(z.origins)
    jac: list[list[Term]] = [[0.0] * n for _ in range(m)]
    for i in range(n):
        a = joint_axis[i]
        lin: list[Term]
        ang: list[Term]
        if z.prismatic[i]:
            lin, ang = a, [0.0, 0.0, 0.0]
        else:
            d = [em.var(em.sub(pos[r], joint_pos[i][r])) for r in range(3)]
            lin = [
                em.var(em.sub(em.mul(a[1], d[2]), em.mul(a[2], d[1]))),
                em.var(em.sub(em.mul(a[2], d[0]), em.mul(a[0], d[2]))),
                em.var(em.sub(em.mul(a[0], d[1]), em.mul(a[1], d[0]))),
            ]
            ang = a
        col = lin + ang
        for r in range(m):
            jac[r][i] = col[r]
    return pos, flat_rot, [jac[r][i] for r in range(m) for i in range(n)]


def _emit_solve(em: _Emitter, m: int, n: int) -> list[Term]:
    """dq = Jᵀ (J Jᵀ + lam·I)⁻¹ e with J given as j{r}_{c}, e as e{r}: Cholesky, unrolled."""
    a = {}
    for r in range(m):
        for c in range(r + 1):
            terms = [f"j{r}_{k}*j{c}_{k}" for k in range(n)]
            if r == c:
                terms.append("lam")
            a[r, c] = em.var("(" + " + ".join(terms) + ")")
    low: dict[tuple[int, int], Term] = {}
    for r in range(m):
        for c in range(r + 1):
            s = a[r, c]
            for k in range(c):
                s = f"({s} - {low[r, k]}*{low[c, k]})"
            if r == c:
                low[r, r] = em.var(f"sqrt({s})")
            else:
                low[r, c] = em.var(f"({s})/{low[c, c]}")
    y: list[Term] = []
    for r in range(m):  # L y = e
        s = f"e{r}"
        for k in range(r):
            s = f"({s} - {low[r, k]}*{y[k]})"
        y.append(em.var(f"({s})/{low[r, r]}"))
    x: list[Term] = [0.0] * m  # each set below, last first
    for r in reversed(range(m)):  # Lᵀ x = y
        s = y[r]
        for k in range(r + 1, m):
            s = f"({s} - {low[k, r]}*{x[k]})"
        x[r] = em.var(f"({s})/{low[r, r]}")
    return [em.var("(" + " + ".join(f"j{r}_{c}*{x[r]}" for r in range(m)) + ")") for c in range(n)]


def compile_chain(z: ZChain, m: int, lower, upper, max_step: float):
    """Generated functions (fk, fk_jac, solve, advance) for one chain and m error rows (6 or 3)."""
    n = len(z.origins)
    qargs = ", ".join(f"q{i}" for i in range(n))
    source = []

    em = _Emitter()
    pos, rot, _ = _emit_chain(em, z, jacobian=False, m=m)
    source += [
        f"def fk({qargs}):",
        *em.lines,
        f"    return ({', '.join(map(str, pos + rot))},)",
        "",
    ]

    em = _Emitter()
    pos, rot, jac = _emit_chain(em, z, jacobian=True, m=m)
    source += [
        f"def fk_jac({qargs}):",
        *em.lines,
        f"    return ({', '.join(map(str, pos + rot))},), ({', '.join(map(str, jac))},)",
        "",
    ]

    em = _Emitter()
    jnames = ", ".join(f"j{r}_{c}" for r in range(m) for c in range(n))
    enames = ", ".join(f"e{r}" for r in range(m))
    dq = _emit_solve(em, m, n)
    source += [
        "def solve(jac, err, lam):",
        f"    ({jnames},) = jac",
        f"    ({enames},) = err" if m > 1 else "    (e0,) = err",
        *em.lines,
        f"    return ({', '.join(map(str, dq))},)",
        "",
    ]
    qs = ", ".join(f"q{i}" for i in range(n))
    ds = ", ".join(f"d{i}" for i in range(n))
    inside = " and ".join(f"{lower[i]!r} <= q{i} + d{i} <= {upper[i]!r}" for i in range(n))
    source += [
        "def advance(q, dq):",
        "    # q + dq when it stays within the limits (shortened to max_step), else None",
        f"    ({qs},) = q",
        f"    ({ds},) = dq",
        f"    if not ({inside}):",
        "        return None",
        f"    s = {' + '.join(f'd{i}*d{i}' for i in range(n))}",
        f"    if s > {max_step * max_step!r}:",
        f"        k = sqrt({max_step * max_step!r} / s)",
        f"        return [{', '.join(f'q{i} + k*d{i}' for i in range(n))}]",
        f"    return [{', '.join(f'q{i} + d{i}' for i in range(n))}]",
        "",
    ]
    namespace = {"cos": math.cos, "sin": math.sin, "sqrt": math.sqrt}
    # our own generated source (numbers from the URDF, formatted with repr), compiled once
    exec(compile("\n".join(source), f"<spatial_ik m={m} n={n}>", "exec"), namespace)  # noqa: S102
    return namespace["fk"], namespace["fk_jac"], namespace["solve"], namespace["advance"]
