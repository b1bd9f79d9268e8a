"""Inverse kinematics of a spatial serial chain: damped least squares within joint limits.

Two paths over the same algorithm, both numpy/`math` only (no torch, no transport):

- `SpatialIK.solve` — one pose. The per-call overhead of numpy on 6×7 arrays would dominate, so
  the chain's forward kinematics, geometric Jacobian and the 6×6 damped normal-equation solve are
  generated once per chain as straight-line Python over floats (`_compile`): constant transforms
  folded in, zero and unit factors dropped, no loops and no arrays inside an iteration.
- `SpatialIK.solve_batch` — many poses at once, vectorised numpy over the poses still unsolved
  (an active set that shrinks as poses converge).

The step is Levenberg–Marquardt on the pose error e = (p* − p, log(R* Rᵀ)) in the world frame:
dq = Jᵀ (J Jᵀ + λ I)⁻¹ e. λ shrinks after a step that lowers |e|² and grows (the step is retried)
after one that does not. Joint limits by projection: the joints a step would push past a limit
are moved to the limit, and the others solved again, without those columns, for the error that
leaves (repeated while that pushes further joints out). Measured on 3000 iiwa poses, the first
attempt from the mid-limit pose solved 72 % when such joints were instead frozen where they were
(columns dropped, then clamped) and 96 % with the projection. Steps are capped at `max_step`.
An attempt stalls when |e|² has not halved over `stall_window` evaluations (or λ passes
`damping_max`); the first stall resets λ and goes on, the second ends the attempt, as do the
tolerance and `max_iterations`. Restarts come from further seeds, then uniformly random
configurations within the limits.

Orientation error is the rotation vector (axis · angle, the log map of SO(3)) of R* Rᵀ, so its
norm is the angle between the two orientations in radians, and it matches the angular rows of
the geometric Jacobian. Position-only solving drops the three angular rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.kinematics import ik_kernel
from services.kinematics.urdf import SerialChain, ZChain

# ---------------------------------------------------------------------------- pose error


def rotation_log(rot) -> np.ndarray:
    """Rotation vectors (..., 3) of rotation matrices (..., 3, 3): axis · angle, angle in [0, π]."""
    r = np.asarray(rot, dtype=float)
    v = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    cos_t = np.clip((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    sin_t = 0.5 * np.linalg.norm(v, axis=-1)
    theta = np.arctan2(sin_t, cos_t)
    with np.errstate(divide="ignore", invalid="ignore"):
        # θ / (2 sin θ), with its series near 0 (where both vanish)
        k = np.where(theta < 1e-6, 0.5 + theta * theta / 12.0, theta / (2.0 * sin_t))
    out = k[..., None] * v
    near_pi = theta > math.pi - 1e-4
    if np.any(near_pi):
        out[near_pi] = _log_near_pi(r[near_pi], theta[near_pi], v[near_pi])
    return out


def _log_near_pi(r: np.ndarray, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Near θ = π the antisymmetric part vanishes; the axis comes from the symmetric part
    (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·a aᵀ, its sign from the antisymmetric part."""
    cos_t = np.cos(theta)
    sym = 0.5 * (r + np.swapaxes(r, -1, -2)) - cos_t[:, None, None] * np.eye(3)
    col = np.argmax(np.diagonal(sym, axis1=-2, axis2=-1), axis=-1)
    a = sym[np.arange(len(r)), :, col]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    sign = np.where(np.einsum("ni,ni->n", a, v) < 0, -1.0, 1.0)
    return (sign * theta)[:, None] * a


def pose_error(target, current) -> np.ndarray:
    """(..., 6): position error p* − p (m) and rotation vector of R* Rᵀ (rad), world frame.

    `target` and `current` are homogeneous poses (..., 4, 4); they broadcast."""
    t = np.asarray(target, dtype=float)
    c = np.asarray(current, dtype=float)
    dp = t[..., :3, 3] - c[..., :3, 3]
    return np.concatenate(
        [dp, rotation_log(t[..., :3, :3] @ np.swapaxes(c[..., :3, :3], -1, -2))], -1
    )


def pose_error_norms(target, current) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and orientation error (rad, the angle between the orientations)."""
    e = pose_error(target, current)
    return np.linalg.norm(e[..., :3], axis=-1), np.linalg.norm(e[..., 3:], axis=-1)


def _rotvec_scalar(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """`rotation_log` of one matrix given row-major, as a 3-tuple (the single-pose path)."""
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    sin_t = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_t = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(sin_t, cos_t)
    if theta < 1e-6:
        k = 0.5 + theta * theta / 12.0
    elif theta < math.pi - 1e-4:
        k = theta / (2.0 * sin_t)
    else:
        w = _log_near_pi(
            np.array([[[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]]),
            np.array([theta]),
            np.array([[vx, vy, vz]]),
        )[0]
        return float(w[0]), float(w[1]), float(w[2])
    return k * vx, k * vy, k * vz


# ---------------------------------------------------------------------------- code generation (one pose)


class _Emitter:
    """Straight-line code over scalars that are either float constants or variable names."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.n = 0

    def var(self, expr) -> object:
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
    rot = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    pos = [0.0, 0.0, 0.0]
    joint_pos, joint_axis = [], []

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
    jac = [[0.0] * n for _ in range(m)]
    for i in range(n):
        a = joint_axis[i]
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


def _emit_solve(em: _Emitter, m: int, n: int) -> list[str]:
    """dq = Jᵀ (J Jᵀ + lam·I)⁻¹ e with J given as j{r}_{c}, e as e{r}: Cholesky, unrolled."""
    a = {}
    for r in range(m):
        for c in range(r + 1):
            terms = [f"j{r}_{k}*j{c}_{k}" for k in range(n)]
            if r == c:
                terms.append("lam")
            a[r, c] = em.var("(" + " + ".join(terms) + ")")
    low = {}
    for r in range(m):
        for c in range(r + 1):
            s = a[r, c]
            for k in range(c):
                s = f"({s} - {low[r, k]}*{low[c, k]})"
            if r == c:
                low[r, r] = em.var(f"sqrt({s})")
            else:
                low[r, c] = em.var(f"({s})/{low[c, c]}")
    y = []
    for r in range(m):  # L y = e
        s = f"e{r}"
        for k in range(r):
            s = f"({s} - {low[r, k]}*{y[k]})"
        y.append(em.var(f"({s})/{low[r, r]}"))
    x = [None] * m
    for r in reversed(range(m)):  # Lᵀ x = y
        s = y[r]
        for k in range(r + 1, m):
            s = f"({s} - {low[k, r]}*{x[k]})"
        x[r] = em.var(f"({s})/{low[r, r]}")
    return [em.var("(" + " + ".join(f"j{r}_{c}*{x[r]}" for r in range(m)) + ")") for c in range(n)]


def _compile(z: ZChain, m: int, lower, upper, max_step: float):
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
        f"    return ({', '.join(dq)},)",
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


# ---------------------------------------------------------------------------- results and options


@dataclass(frozen=True)
class DLSOptions:
    tol_position: float = 1e-5  # m
    tol_orientation: float = 1e-5  # rad
    position_only: bool = False
    max_iterations: int = 40  # Jacobian evaluations per attempt
    damping: float = 1e-2  # initial λ (added to the diagonal of J Jᵀ, m² / rad²)
    damping_min: float = 1e-12
    damping_max: float = 1e2  # past this the attempt has stalled
    damping_up: float = 5.0
    damping_down: float = 0.1
    # An attempt whose squared error has not fallen below stall_ratio × what it was stall_window
    # Jacobian evaluations ago has settled in a local minimum (typically against a joint limit):
    # a restart from another seed is cheaper than crawling on.
    stall_window: int = 8
    stall_ratio: float = 0.5
    # On the first such stall (or λ past damping_max) λ is reset to `damping` and the attempt goes
    # on from where it is: a λ grown large while crawling along a limit is often all that holds it.
    stall_resets: int = 1
    max_step: float = 1.0  # rad (m for prismatic joints): longer steps are scaled down to this

    def __post_init__(self) -> None:
        for name in ("tol_position", "tol_orientation", "damping", "damping_min", "damping_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be ≥ 1, got {self.max_iterations!r}")
        if not (self.damping_up > 1 and 0 < self.damping_down < 1):
            raise ValueError("damping_up must be > 1 and damping_down in (0, 1)")


@dataclass
class IKSolution:
    q: np.ndarray  # (dof,), within the joint limits
    ok: bool  # errors within tolerance
    position_error: float  # m
    orientation_error: float  # rad, measured (also when solving for position only)
    iterations: int  # Jacobian evaluations over all attempts
    attempts: int  # seeds and restarts tried


@dataclass
class BatchIKSolution:
    q: np.ndarray  # (N, dof)
    ok: np.ndarray  # (N,) bool
    position_error: np.ndarray  # (N,)
    orientation_error: np.ndarray  # (N,)
    attempts: np.ndarray  # (N,) int
    iterations: int = 0  # batched Jacobian evaluations (over the active set)
    stats: dict = field(default_factory=dict)

    @property
    def solve_rate(self) -> float:
        return float(np.mean(self.ok)) if len(self.ok) else 0.0


# ---------------------------------------------------------------------------- the solver


def spd_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x (N, m) with a x = b for symmetric positive definite a (N, m, m), b (N, m): Cholesky
    unrolled over the m ≤ 6 entries, vectorised over N (4× faster than np.linalg.solve's
    per-matrix LU at N = 10,000, m = 6)."""
    m = a.shape[-1]
    low = [[None] * m for _ in range(m)]
    for j in range(m):
        s = a[:, j, j].copy()
        for k in range(j):
            s -= low[j][k] * low[j][k]
        d = np.sqrt(s)
        low[j][j] = d
        inv = 1.0 / d
        for i in range(j + 1, m):
            s = a[:, i, j].copy()
            for k in range(j):
                s -= low[i][k] * low[j][k]
            low[i][j] = s * inv
    y = []
    for i in range(m):
        s = b[:, i].copy()
        for k in range(i):
            s -= low[i][k] * y[k]
        y.append(s / low[i][i])
    x = [None] * m
    for i in reversed(range(m)):
        s = y[i]
        for k in range(i + 1, m):
            s = s - low[k][i] * x[k]
        x[i] = s / low[i][i]
    return np.stack(x, -1)


class SeedLibrary:
    """Configurations drawn uniformly within the limits, with their tip poses: the configurations
    whose poses are nearest a target are seeds for it (restarts that already sit near a
    solution, unlike random ones). Distance |Δp|² + w·|ΔR|²_F (≈ |Δp|² + 2w·θ²), brute force."""

    CHUNK = 64

    # Its own random stream: a library drawn from the same stream as an evaluation's targets
    # would hold their exact answers (seed 0 is what benchmarks and tests reach for first).
    DEFAULT_SEED = 0x5EED_11B

    def __init__(
        self,
        ik: SpatialIK,
        size: int = 20_000,
        seed: int = DEFAULT_SEED,
        orientation_weight: float = 0.5,
    ) -> None:
        if size < 1:
            raise ValueError(f"size must be ≥ 1, got {size!r}")
        self.position_only = ik.rows == 3
        self.weight = math.sqrt(orientation_weight)
        self.q = np.random.default_rng(seed).uniform(ik.lower, ik.upper, (size, ik.dof))
        # float32: distances only rank candidates, and half the bytes is faster to scan
        self.features = self._features(ik.fk_batch(self.q)).astype(np.float32)
        self.norms = np.einsum("ni,ni->n", self.features, self.features)
        # |f − g|² − |f|² = −2 f·g + |g|²: one matrix product with [f, 1] gives every row's
        # ranking, with no further passes over the distance matrix before the argmin.
        self._ranking = np.ascontiguousarray(np.concatenate([-2.0 * self.features, self.norms[:, None]], axis=1).T)

    def _features(self, poses: np.ndarray) -> np.ndarray:
        if self.position_only:
            return np.ascontiguousarray(poses[:, :3, 3])
        return np.concatenate(
            [poses[:, :3, 3], self.weight * poses[:, :3, :3].reshape(-1, 9)], axis=1
        )

    def nearest(self, targets: np.ndarray, k: int = 4) -> np.ndarray:
        """(M, k, dof): the k library configurations nearest each target (M, 4, 4), nearest first."""
        f = self._features(np.asarray(targets, dtype=float).reshape(-1, 4, 4)).astype(np.float32)
        f = np.concatenate([f, np.ones((len(f), 1), np.float32)], axis=1)
        k = min(k, len(self.q))
        idx = np.empty((len(f), k), dtype=np.intp)
        for start in range(0, len(f), self.CHUNK):  # bounded distance matrices (≤ 5 MB)
            d = f[start : start + self.CHUNK] @ self._ranking
            rows = np.arange(len(d))
            # k passes of argmin: for small k ~50× faster than np.argpartition here
            for j in range(k):
                idx[start + rows, j] = best = np.argmin(d, axis=1)
                d[rows, best] = np.inf
        return self.q[idx]


def pose_flat(target: np.ndarray) -> tuple:
    """(px, py, pz, r00, r01, …, r22): a 4×4 pose as the single-pose path's float tuple."""
    return (*target[:3, 3].tolist(), *target[:3, :3].ravel().tolist())


def _pose_of(flat12) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = flat12[:3]
    out[:3, :3] = np.reshape(flat12[3:], (3, 3))
    return out


def as_pose(target) -> np.ndarray:
    t = np.asarray(target, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"target: expected a 4×4 pose, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("target: pose holds non-finite values")
    return t


class SpatialIK:
    """Damped least squares IK for one `SerialChain`, within its joint limits."""

    def __init__(self, chain: SerialChain, options: DLSOptions | None = None) -> None:
        self.chain = chain
        self.options = options or DLSOptions()
        self.dof = chain.dof
        self.lower = chain.lower.astype(float)
        self.upper = chain.upper.astype(float)
        self.zchain = ZChain.of(chain)
        self.rows = 3 if self.options.position_only else 6
        self._fk, self._fk_jac, self._solve, self._advance = _compile(
            self.zchain,
            self.rows,
            [float(v) for v in self.lower],
            [float(v) for v in self.upper],
            self.options.max_step,
        )
        self._lo = [float(v) for v in self.lower]
        self._hi = [float(v) for v in self.upper]
        # The compiled attempt (`ik_kernel`), when numba imports: same algorithm, ~10× faster.
        self.compiled = ik_kernel.AVAILABLE
        self._arrays = ik_kernel.chain_arrays(self.zchain)
        self._kopt: dict = {}
        self.projections = 3  # passes of the limit projection per step
        # The batch's later rounds hold the hard poses, whose attempts mostly fail: there an
        # attempt is cut shorter (a batched iteration waits for its slowest row) and more random
        # restarts run instead (Panda, 10,000 poses: 0.55 → 0.40 s at the same solve rate).
        self.restart_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 15), stall_resets=0
        )
        # ... and its first round stops crawling attempts sooner too (Panda: 91 % solved either way)
        self.first_batch_options = replace(
            self.options, max_iterations=min(self.options.max_iterations, 25)
        )
        self.batch_projections = 1  # one pass: further passes cost more rows of work than they save

    # ------------------------------------------------------------ forward kinematics

    def fk(self, q) -> np.ndarray:
        """Tip pose (4, 4) of one configuration (the generated code; agrees with `chain.fk`)."""
        v = self._fk(*(float(x) for x in q))
        out = np.eye(4)
        out[:3, 3] = v[:3]
        out[:3, :3] = np.reshape(v[3:], (3, 3))
        return out

    def fk_batch(self, q) -> np.ndarray:
        """Tip poses (N, 4, 4) of configurations (N, dof), vectorised."""
        return self._batch_fk_jac(np.asarray(q, dtype=float), jacobian=False)[0]

    def clamp(self, q) -> np.ndarray:
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper, (n, self.dof))

    # ------------------------------------------------------------ one pose

    def _error(self, target_flat, pose):
        px, py, pz, r00, r01, r02, r10, r11, r12, r20, r21, r22 = pose
        tx, ty, tz, a00, a01, a02, a10, a11, a12, a20, a21, a22 = target_flat
        ex, ey, ez = tx - px, ty - py, tz - pz
        if self.rows == 3:
            return (ex, ey, ez), math.sqrt(ex * ex + ey * ey + ez * ez), 0.0
        # R* Rᵀ, row-major
        wx, wy, wz = _rotvec_scalar(
            a00 * r00 + a01 * r01 + a02 * r02, a00 * r10 + a01 * r11 + a02 * r12, a00 * r20 + a01 * r21 + a02 * r22,
            a10 * r00 + a11 * r01 + a12 * r02, a10 * r10 + a11 * r11 + a12 * r12, a10 * r20 + a11 * r21 + a12 * r22,
            a20 * r00 + a21 * r01 + a22 * r02, a20 * r10 + a21 * r11 + a22 * r12, a20 * r20 + a21 * r21 + a22 * r22,
        )  # fmt: skip
        return (
            (ex, ey, ez, wx, wy, wz),
            math.sqrt(ex * ex + ey * ey + ez * ez),
            math.sqrt(wx * wx + wy * wy + wz * wz),
        )

    def _kernel_options(self, opt: DLSOptions, projections: int) -> np.ndarray:
        key = (opt, projections)
        vec = self._kopt.get(key)
        if vec is None:
            vec = self._kopt[key] = ik_kernel.option_vector(opt, projections)
        return vec

    def _refine(self, target_flat, q0):
        """One LM attempt from q0 (a list, clamped here): (q, ok, pos_err, rot_err, iterations)."""
        if self.compiled:
            q = np.empty(self.dof)
            o, p, t = self._arrays
            ok, ep, er, it = ik_kernel.refine(
                o, p, t, self.lower, self.upper, np.asarray(target_flat, dtype=float),
                np.asarray(q0, dtype=float), self._kernel_options(self.options, self.projections),
                self.rows, q,
            )  # fmt: skip
            return q, ok, ep, er, it
        return self._refine_python(target_flat, q0)

    def _refine_python(self, target_flat, q0):
        """`_refine` in the generated straight-line Python (no numba)."""
        opt = self.options
        lo, hi = self._lo, self._hi
        n = self.dof
        tol_p, tol_r = opt.tol_position, opt.tol_orientation
        q = [min(max(v, lo[i]), hi[i]) for i, v in enumerate(q0)]
        pose, jac = self._fk_jac(*q)
        e, ep, er = self._error(target_flat, pose)
        cost = sum(v * v for v in e)
        lam = opt.damping
        iterations = 1
        window, ratio, max_step2 = opt.stall_window, opt.stall_ratio, opt.max_step * opt.max_step
        history = [cost]
        resets, since = opt.stall_resets, 0
        while True:
            if ep <= tol_p and er <= tol_r:
                return q, True, ep, er, iterations
            if iterations >= opt.max_iterations:
                return q, False, ep, er, iterations
            if lam > opt.damping_max or (
                iterations - since > window and cost > ratio * history[iterations - 1 - window]
            ):
                if not resets:
                    return q, False, ep, er, iterations
                resets, since, lam = resets - 1, iterations - 1, opt.damping
            dq = self._solve(jac, e, lam)
            cand = self._advance(q, dq)
            if cand is None:
                # The joints the step would push past a limit go to the limit; the others are
                # solved again, without those columns, for the error that leaves (repeated while
                # that pushes further joints past theirs).
                rows = self.rows
                shift: dict[int, float] = {}
                jl = list(jac)
                e_rest = list(e)
                for _ in range(self.projections):
                    blocked = [
                        i for i in range(n) if i not in shift and not lo[i] <= q[i] + dq[i] <= hi[i]
                    ]
                    if not blocked:
                        break
                    for i in blocked:
                        d = shift[i] = min(max(q[i] + dq[i], lo[i]), hi[i]) - q[i]
                        for r in range(rows):
                            e_rest[r] -= jl[r * n + i] * d
                            jl[r * n + i] = 0.0
                    dq = list(self._solve(jl, e_rest, lam))
                    for i, d in shift.items():
                        dq[i] = d
                step2 = sum(v * v for v in dq)
                if step2 > max_step2:
                    k = math.sqrt(max_step2 / step2)
                    dq = [v * k for v in dq]
                cand = [min(max(q[i] + dq[i], lo[i]), hi[i]) for i in range(n)]
            c_pose, c_jac = self._fk_jac(*cand)
            iterations += 1
            c_e, c_ep, c_er = self._error(target_flat, c_pose)
            c_cost = sum(v * v for v in c_e)
            if c_cost < cost:
                q, jac, e, ep, er, cost = cand, c_jac, c_e, c_ep, c_er, c_cost
                lam = max(lam * opt.damping_down, opt.damping_min)
            else:
                lam *= opt.damping_up
            history.append(cost)

    def first_converged(self, target12: np.ndarray, seeds: np.ndarray) -> IKSolution:
        """Attempts (compiled) from `seeds` (K, dof) in order until one converges, for a target in
        `ik_kernel.flat_targets` form; the lowest-error attempt with `ok` False if none does."""
        q = np.empty(self.dof)
        o, p, t = self._arrays
        attempts, ok, ep, er, it = ik_kernel.first_converged(
            o, p, t, self.lower, self.upper, target12, np.ascontiguousarray(seeds, dtype=float),
            self._kernel_options(self.options, self.projections), self.rows, q,
        )  # fmt: skip
        if self.rows == 3:
            er = self._orientation_error(_pose_of(target12), q)
        return IKSolution(q, bool(ok), ep, er, it, attempts)

    def seed_cost(self, target, q) -> float:
        """|e|² of the pose error at q (clamped), the quantity the steps lower (m² + rad²)."""
        target = as_pose(target)
        return self.flat_cost(
            pose_flat(target),
            [min(max(float(v), lo), hi) for v, lo, hi in zip(q, self._lo, self._hi)],
        )

    def refine(self, target, q0) -> IKSolution:
        """One attempt from `q0` (clamped into the limits first)."""
        target = as_pose(target)
        q, ok, ep, er, it = self._refine(pose_flat(target), [float(v) for v in q0])
        return IKSolution(
            np.array(q), ok, ep, self._orientation_error(target, q) if self.rows == 3 else er, it, 1
        )

    def _orientation_error(self, target, q) -> float:
        return float(pose_error_norms(target, self.fk(q))[1])

    def solve(
        self,
        target,
        seeds=(),
        q_current=None,
        *,
        restarts: int = 48,
        solutions: int = 1,
        rng: np.random.Generator | None = None,
    ) -> IKSolution:
        """Joints reaching `target` (4×4): attempts from each of `seeds` in order, then up to
        `restarts` uniformly random configurations within the limits.

        Stops at the first `solutions` converged attempts and returns the one nearest (Euclidean,
        rad) to `q_current` (the first converged one when `q_current` is None). When none
        converges, the attempt with the lowest error is returned with `ok` False."""
        target = as_pose(target)
        return self.solve_checked(
            target,
            pose_flat(target),
            seeds,
            q_current,
            restarts=restarts,
            solutions=solutions,
            rng=rng,
        )

    def solve_checked(
        self, target, flat, seeds, q_current, *, restarts: int, solutions: int, rng
    ) -> IKSolution:
        """`solve` for a target already validated, with its `pose_flat` (callers that also use
        the flat form, like the PINN's hybrid solve, skip a second validation)."""
        current = None if q_current is None else [float(v) for v in q_current]
        found: list[tuple] = []
        best = None
        iterations = attempts = 0

        def attempts_from():
            yield from seeds
            generator = rng if rng is not None else np.random.default_rng()
            for _ in range(restarts):
                yield generator.uniform(self.lower, self.upper)

        for seed in attempts_from():
            q, ok, ep, er, it = self._refine(flat, [float(v) for v in seed])
            iterations += it
            attempts += 1
            if ok:
                found.append((q, ep, er))
                if len(found) >= solutions:
                    break
            elif best is None or ep + er < best[1] + best[2]:
                best = (q, ep, er)
        if found:
            if current is not None and len(found) > 1:
                q, ep, er = min(
                    found, key=lambda f: sum((a - b) ** 2 for a, b in zip(f[0], current))
                )
            else:
                q, ep, er = found[0]
            ok = True
        elif best is not None:
            (q, ep, er), ok = best, False
        else:
            raise ValueError("seeds: nothing to start from (no seeds and restarts = 0)")
        if self.rows == 3:
            er = self._orientation_error(target, q)
        return IKSolution(np.array(q), ok, ep, er, iterations, attempts)

    def flat_cost(self, flat, q) -> float:
        """|e|² at q (a sequence within the limits) for a target in `pose_flat` form."""
        e, _, _ = self._error(flat, self._fk(*q))
        return sum(v * v for v in e)

    # ------------------------------------------------------------ many poses

    def _batch_fk_jac(self, q: np.ndarray, jacobian: bool = True):
        """Tip poses (N, 4, 4) and Jacobians (N, rows, dof) of q (N, dof), from the z-form."""
        z = self.zchain
        pos, cols, joint_pos, joint_axis = z.frames(q)
        pose = np.zeros((len(q), 4, 4))
        for j in range(3):
            pose[:, :3, j] = cols[j]
        pose[:, :3, 3] = pos
        pose[:, 3, 3] = 1.0
        if not jacobian:
            return pose, None
        jac = np.empty((len(q), self.rows, self.dof))
        for i in range(self.dof):
            a = joint_axis[i]
            if z.prismatic[i]:
                jac[:, :3, i] = a
                if self.rows == 6:
                    jac[:, 3:, i] = 0.0
                continue
            d = pos - joint_pos[i]
            ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
            dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
            # a × d by components: np.cross costs more in axis handling than in arithmetic here
            jac[:, 0, i] = ay * dz - az * dy
            jac[:, 1, i] = az * dx - ax * dz
            jac[:, 2, i] = ax * dy - ay * dx
            if self.rows == 6:
                jac[:, 3:, i] = a
        return pose, jac

    def _batch_error(self, targets, pose):
        if self.rows == 3:
            e = targets[:, :3, 3] - pose[:, :3, 3]
            return e, np.sqrt(np.einsum("ni,ni->n", e, e)), np.zeros(len(e))
        e = pose_error(targets, pose)
        ep = np.sqrt(np.einsum("ni,ni->n", e[:, :3], e[:, :3]))
        er = np.sqrt(np.einsum("ni,ni->n", e[:, 3:], e[:, 3:]))
        return e, ep, er

    def _batch_step(self, jac, e, lam, q):
        """The LM step for each row, limit-blocked columns dropped, clamped into the limits."""
        eye = np.eye(self.rows)
        dq = np.einsum(
            "nrj,nr->nj", jac, spd_solve(jac @ np.swapaxes(jac, 1, 2) + lam[:, None, None] * eye, e)
        )
        cand = q + dq
        blocked = (cand < self.lower) | (cand > self.upper)
        # as in `_refine`: blocked joints go to their limit, the others solve for the rest
        fixed = np.zeros_like(blocked)
        for _ in range(self.batch_projections):
            rows = np.flatnonzero(blocked.any(axis=1))
            if not rows.size:
                break
            fixed[rows] |= blocked[rows]
            b = fixed[rows]
            jr = jac[rows]
            shift = np.where(b, np.clip(cand[rows], self.lower, self.upper) - q[rows], 0.0)
            e_rest = e[rows] - np.einsum("nij,nj->ni", jr, shift)
            jb = jr * ~b[:, None, :]
            # (J M)(J M)ᵀ = (J M) Jᵀ for a 0/1 diagonal M
            free = np.einsum(
                "nrj,nr->nj",
                jb,
                spd_solve(jb @ np.swapaxes(jr, 1, 2) + lam[rows, None, None] * eye, e_rest),
            )
            dq[rows] = np.where(b, shift, free)
            cand = q + dq
            blocked = ((cand < self.lower) | (cand > self.upper)) & ~fixed
        step = np.sqrt(np.einsum("ni,ni->n", dq, dq))
        long = step > self.options.max_step
        if long.any():
            dq[long] *= (self.options.max_step / step[long])[:, None]
        return np.clip(q + dq, self.lower, self.upper)

    def _batch_refine(self, targets: np.ndarray, q0: np.ndarray, opt: DLSOptions | None = None):
        """One LM attempt for every row (vectorised over the rows still active: converged,
        stalled or exhausted rows leave). Returns q, ok, pos_err, rot_err, batched iterations."""
        opt = opt or self.options
        n = len(targets)
        if self.compiled:
            o, p, t = self._arrays
            q = np.empty((n, self.dof))
            ok, ep, er = np.empty(n, dtype=bool), np.empty(n), np.empty(n)
            total = ik_kernel.refine_many(
                o, p, t, self.lower, self.upper, ik_kernel.flat_targets(targets),
                np.ascontiguousarray(q0, dtype=float),
                self._kernel_options(opt, self.projections), self.rows, q, ok, ep, er,
            )  # fmt: skip
            return q, ok, ep, er, total
        q = self.clamp(q0)
        pose, jac = self._batch_fk_jac(q)
        e, ep, er = self._batch_error(targets, pose)
        cost = np.einsum("ni,ni->n", e, e)
        lam = np.full(n, opt.damping)
        ok = (ep <= opt.tol_position) & (er <= opt.tol_orientation)
        active = np.flatnonzero(~ok)
        window = opt.stall_window
        history = np.empty((opt.max_iterations + 1, n))  # cost after each Jacobian evaluation
        history[0] = cost
        resets = np.full(n, opt.stall_resets)
        since = np.zeros(n, dtype=int)  # the evaluation from which the stall window counts
        iterations = 1
        while active.size and iterations < opt.max_iterations:
            cand = self._batch_step(jac[active], e[active], lam[active], q[active])
            c_pose, c_jac = self._batch_fk_jac(cand)
            c_e, c_ep, c_er = self._batch_error(targets[active], c_pose)
            c_cost = np.einsum("ni,ni->n", c_e, c_e)
            better = c_cost < cost[active]
            acc = active[better]
            q[acc], jac[acc], e[acc], ep[acc], er[acc], cost[acc] = (
                cand[better], c_jac[better], c_e[better], c_ep[better], c_er[better], c_cost[better]
            )  # fmt: skip
            lam[acc] = np.maximum(lam[acc] * opt.damping_down, opt.damping_min)
            rej = active[~better]
            lam[rej] *= opt.damping_up
            history[iterations, active] = cost[active]
            iterations += 1
            ok[active] = (ep[active] <= opt.tol_position) & (er[active] <= opt.tol_orientation)
            active = active[~ok[active]]
            stalled = lam[active] > opt.damping_max
            if iterations > window:
                old = history[iterations - 1 - window, active]
                stalled |= (iterations - since[active] > window) & (
                    cost[active] > opt.stall_ratio * old
                )
            give_up = stalled & (resets[active] == 0)
            reset = active[stalled & ~give_up]
            resets[reset] -= 1
            since[reset] = iterations - 1
            lam[reset] = opt.damping
            active = active[~give_up]
        return q, ok, ep, er, iterations

    def solve_batch(
        self,
        targets,
        seeds=None,
        *,
        restarts: int = 128,
        width: int = 4,
        row_budget: int = 1024,
        rng: np.random.Generator | None = None,
        more_seeds=None,
        more_seeds_at: int | None = None,
    ) -> BatchIKSolution:
        """Joints for many poses (N, 4, 4).

        `seeds` (N, K, dof) or (N, dof), in order of preference (e.g. nearest to the current pose
        first; default: the mid-limit pose): the first seed of every pose, then for the poses still
        unsolved the next seeds, several at once, and so on; then uniformly random configurations,
        several at once, until `restarts` of them were tried. A round tries at least `width` seeds
        per pose (random ones) and as many more as keep it within `row_budget` attempts: a batched
        iteration costs about the same for a few rows as for a few thousand, so the last hard
        poses get many restarts in one round rather than one round each. Of the attempts of one
        round the first converged in order is kept, so preference holds within a round too.

        `more_seeds(indices) -> (len(indices), K2, dof)`, when given, is asked once, when the
        first `more_seeds_at` seeds (default: all) have been tried, for further seeds of the poses
        still unsolved, tried next (e.g. `SeedLibrary.nearest`: worth computing only for the few
        hard poses)."""
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 3 or targets.shape[1:] != (4, 4):
            raise ValueError(f"targets: expected (N, 4, 4), got shape {targets.shape}")
        if not np.all(np.isfinite(targets)):
            raise ValueError("targets: poses hold non-finite values")
        if width < 1 or row_budget < 1:
            raise ValueError(f"width and row_budget must be ≥ 1, got {width!r}, {row_budget!r}")
        n = len(targets)
        if seeds is None:
            seeds = np.broadcast_to(self.chain.mid_pose(), (n, 1, self.dof))
        seeds = np.asarray(seeds, dtype=float)
        if seeds.ndim == 2:
            seeds = seeds[:, None, :]
        if seeds.ndim != 3 or seeds.shape[0] != n or seeds.shape[2] != self.dof:
            raise ValueError(f"seeds: expected (N, K, {self.dof}) with N = {n}, got {seeds.shape}")
        generator = rng if rng is not None else np.random.default_rng()
        q = self.clamp(seeds[:, 0]).copy()
        ok = np.zeros(n, dtype=bool)
        ep = np.full(n, np.inf)
        er = np.full(n, np.inf)
        attempts = np.zeros(n, dtype=int)
        iterations = 0
        k_seeds = seeds.shape[1]
        labels = [f"seed{k}" for k in range(k_seeds)]  # names of the seed columns, for the stats
        next_seed, tried_random = 0, 0
        solved_by: dict[str, int] = {}
        while True:
            todo = np.flatnonzero(~ok)
            if not todo.size:
                break
            if more_seeds is not None and next_seed >= min(
                k_seeds, k_seeds if more_seeds_at is None else more_seeds_at
            ):
                extra = np.asarray(more_seeds(todo), dtype=float)
                more_seeds = None
                if extra.ndim != 3 or extra.shape[0] != todo.size or extra.shape[2] != self.dof:
                    raise ValueError(
                        f"more_seeds: expected ({todo.size}, K, {self.dof}), got {extra.shape}"
                    )
                k2 = extra.shape[1]
                grown = np.empty((n, k_seeds + k2, self.dof))
                grown[:, :next_seed] = seeds[:, :next_seed]
                grown[:, next_seed : next_seed + k2] = self.chain.mid_pose()  # solved poses: unused
                grown[todo, next_seed : next_seed + k2] = extra
                grown[:, next_seed + k2 :] = seeds[:, next_seed:]
                seeds, k_seeds = grown, grown.shape[1]
                labels[next_seed:next_seed] = [f"more{j}" for j in range(k2)]
            if next_seed >= k_seeds and tried_random >= restarts:
                break
            fits = max(1, row_budget // todo.size)
            if next_seed < k_seeds:
                kind, k = "seed", next_seed
                w = 1 if k == 0 else min(k_seeds - k, fits)
                start = seeds[todo, k : k + w]
                next_seed += w
            else:
                kind, k = "random", tried_random
                w = min(restarts - k, max(width, fits))
                start = generator.uniform(self.lower, self.upper, (todo.size, w, self.dof))
                tried_random += w
            qk, okk, epk, erk, it = self._batch_refine(
                np.repeat(targets[todo], w, axis=0),
                start.reshape(-1, self.dof),
                self.first_batch_options if k == 0 and kind == "seed" else self.restart_options,
            )
            iterations += it
            qk, okk = qk.reshape(todo.size, w, self.dof), okk.reshape(todo.size, w)
            epk, erk = epk.reshape(todo.size, w), erk.reshape(todo.size, w)
            # the first converged attempt of each pose, else its lowest-error one
            pick = np.where(okk.any(axis=1), np.argmax(okk, axis=1), np.argmin(epk + erk, axis=1))
            rows = np.arange(todo.size)
            qk, okk, epk, erk = qk[rows, pick], okk[rows, pick], epk[rows, pick], erk[rows, pick]
            attempts[todo] += np.where(okk, pick + 1, w)
            better = okk | (epk + erk < ep[todo] + er[todo])
            idx = todo[better]
            q[idx], ok[idx], ep[idx], er[idx] = qk[better], okk[better], epk[better], erk[better]
            if kind == "seed":
                name = labels[k] + (f"..{labels[k + w - 1]}" if w > 1 else "")
            else:
                name = f"random{k}" + (f"..{k + w - 1}" if w > 1 else "")
            solved_by[name] = int(okk.sum())
        if self.rows == 3:
            er = pose_error_norms(targets, self.fk_batch(q))[1]
        return BatchIKSolution(q, ok, ep, er, attempts, iterations, {"solved_by_round": solved_by})
