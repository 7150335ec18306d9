"""An independent reference for the core tests: DH products written from SPEC §1 with numpy.

Nothing here imports robokin.  The built-in arms are typed in from SPEC §2's tables, random
arms are plain numbers, and ``arm_toml`` writes them as table files, so a test can feed robokin
a table and compare what it computes with what the SPEC's formulas give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

PI = math.pi
GIMBAL_PITCHES = (PI / 2, -PI / 2)
SPECIAL_ALPHAS = (0.0, PI / 2, -PI / 2, PI)

# Every property test: deterministic (seeded by hypothesis' derandomize), no deadline (two
# shared cores), few examples.
PROPERTY = settings(
    derandomize=True,
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
)


# --- elementary transforms, as SPEC §1 writes them -----------------------------------------


def Rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def Rx(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=float)


def Ry(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=float)


def Tx(a: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = a
    return T


def Tz(d: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = d
    return T


def xyz_rpy(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF's origin: translation, then ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    T = Rz(rpy[2]) @ Ry(rpy[1]) @ Rx(rpy[0])
    T[:3, 3] = xyz
    return T


# --- arms as plain numbers ------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    type: str  # "revolute" | "prismatic"
    a: float
    alpha: float
    d: float
    theta: float
    lower: float
    upper: float


@dataclass(frozen=True)
class Arm:
    name: str
    convention: str
    rows: tuple[Row, ...]
    base: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    tool: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    @property
    def n(self) -> int:
        return len(self.rows)

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([r.lower for r in self.rows]), np.array([r.upper for r in self.rows])


def dh_A(row: Row, q: float, convention: str) -> np.ndarray:
    """``A_i`` from SPEC §1: the joint variable adds to theta (R) or d (P)."""
    theta = row.theta + (q if row.type == "revolute" else 0.0)
    d = row.d + (q if row.type == "prismatic" else 0.0)
    if convention == "standard":
        return Rz(theta) @ Tz(d) @ Tx(row.a) @ Rx(row.alpha)
    return Rx(row.alpha) @ Tx(row.a) @ Rz(theta) @ Tz(d)


def reference_frames(arm: Arm, q: np.ndarray) -> dict[str, np.ndarray]:
    """``{name: T_base_name}`` for base_link, [frame0,] frame1 … frameN and tool0."""
    out = {"base_link": np.eye(4)}
    T = np.eye(4) if arm.base is None else xyz_rpy(*arm.base)
    if arm.base is not None:
        out["frame0"] = T
    for i, (row, qi) in enumerate(zip(arm.rows, q, strict=True), start=1):
        T = T @ dh_A(row, float(qi), arm.convention)
        out[f"frame{i}"] = T
    out["tool0"] = T if arm.tool is None else T @ xyz_rpy(*arm.tool)
    return out


def random_q(arm: Arm, rng: np.random.Generator, count: int) -> np.ndarray:
    lower, upper = arm.limits()
    return rng.uniform(lower, upper, size=(count, arm.n))


# --- SPEC §2, typed in by hand --------------------------------------------------------------


def _revolute(a: float, alpha: float, d: float, theta: float = 0.0) -> Row:
    return Row("revolute", a, alpha, d, theta, -PI, PI)


ANTHROPOMORPHIC = Arm(
    "anthropomorphic",
    "standard",
    (_revolute(0.0, PI / 2, 2.0), _revolute(2.0, 0.0, 0.0), _revolute(2.0, 0.0, 0.0)),
)
RRRR = Arm(
    "rrrr",
    "standard",
    (
        _revolute(0.0, PI / 2, 0.4),
        _revolute(1.0, 0.0, 0.0),
        _revolute(0.8, 0.0, 0.0),
        _revolute(0.3, 0.0, 0.0),
    ),
)
PRP = Arm(
    "prp",
    "standard",
    (
        Row("prismatic", math.sqrt(0.3**2 + 0.4**2), 0.0, 0.0, math.atan(0.3 / 0.4), 0.0, 1.0),
        Row("revolute", 0.0, PI / 2, 0.2, 0.0, -PI, PI),
        Row("prismatic", 0.0, 0.0, 0.0, 0.0, 0.0, 0.5),
    ),
)
TWO_PI = 2 * PI
UR5 = Arm(
    "ur5",
    "standard",
    tuple(
        Row("revolute", a, alpha, d, 0.0, -TWO_PI, TWO_PI)
        for a, alpha, d in (
            (0.0, PI / 2, 0.089159),
            (-0.425, 0.0, 0.0),
            (-0.39225, 0.0, 0.0),
            (0.0, PI / 2, 0.10915),
            (0.0, -PI / 2, 0.09465),
            (0.0, 0.0, 0.0823),
        )
    ),
)
BUILTINS = {arm.name: arm for arm in (ANTHROPOMORPHIC, RRRR, PRP, UR5)}


# --- table files ----------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'


def arm_toml(arm: Arm) -> str:
    """The table file of an arm, every number written with ``repr``."""
    lines = [f"name = {_toml_string(arm.name)}", f'convention = "{arm.convention}"', ""]
    for which in ("base", "tool"):
        offset = getattr(arm, which)
        if offset is not None:
            xyz, rpy = offset
            lines += [f"[{which}]", f"xyz = [{', '.join(map(repr, xyz))}]"]
            lines += [f"rpy = [{', '.join(map(repr, rpy))}]", ""]
    for row in arm.rows:
        lines += [
            "[[joints]]",
            f'type = "{row.type}"',
            f"a = {row.a!r}",
            f"alpha = {row.alpha!r}",
            f"d = {row.d!r}",
            f"theta = {row.theta!r}",
            f"limits = [{row.lower!r}, {row.upper!r}]",
            "",
        ]
    return "\n".join(lines)


# --- random arms ----------------------------------------------------------------------------


def _offset(rng: np.random.Generator, gimbal: float | None):
    xyz = tuple(float(v) for v in rng.uniform(-0.5, 0.5, 3))
    pitch = gimbal if gimbal is not None else float(rng.uniform(-PI / 2, PI / 2))
    rpy = (float(rng.uniform(-PI, PI)), pitch, float(rng.uniform(-PI, PI)))
    return xyz, rpy


def random_arm(
    rng: np.random.Generator,
    n: int,
    convention: str,
    base_pitch: float | bool | None = False,
    tool_pitch: float | bool | None = False,
    name: str = "random",
) -> Arm:
    """A random arm; ``*_pitch`` False for no offset, None for a random pitch, else the pitch."""
    rows = []
    for _ in range(n):
        kind = "revolute" if rng.random() < 0.6 else "prismatic"
        alpha = float(rng.choice(SPECIAL_ALPHAS)) if rng.random() < 0.5 else rng.uniform(-PI, PI)
        if kind == "revolute":
            lower = float(rng.uniform(-PI, 0.0))
            upper = float(rng.uniform(0.1, PI))
        else:
            lower = float(rng.uniform(-0.5, 0.0))
            upper = float(rng.uniform(0.1, 0.8))
        rows.append(
            Row(
                kind,
                float(rng.uniform(-1.0, 1.0)),
                float(alpha),
                float(rng.uniform(-1.0, 1.0)),
                float(rng.uniform(-PI, PI)),
                lower,
                upper,
            )
        )
    base = None if base_pitch is False else _offset(rng, base_pitch)
    tool = None if tool_pitch is False else _offset(rng, tool_pitch)
    return Arm(name, convention, tuple(rows), base, tool)


_length = st.floats(-1.5, 1.5, allow_nan=False, allow_subnormal=False)
_angle = st.floats(-PI, PI, allow_nan=False, allow_subnormal=False)
_alpha = st.one_of(st.sampled_from(SPECIAL_ALPHAS), _angle)
_pitch = st.one_of(st.sampled_from(GIMBAL_PITCHES), st.floats(-PI / 2, PI / 2))


@st.composite
def _row(draw: st.DrawFn) -> Row:
    kind = draw(st.sampled_from(("revolute", "prismatic")))
    a = draw(st.one_of(st.just(0.0), _length))
    d = draw(st.one_of(st.just(0.0), _length))
    theta = draw(st.one_of(st.just(0.0), _angle))
    if kind == "revolute":
        lower, upper = draw(st.floats(-PI, -0.1)), draw(st.floats(0.1, PI))
    else:
        lower, upper = draw(st.floats(-1.0, -0.05)), draw(st.floats(0.05, 1.0))
    return Row(kind, a, draw(_alpha), d, theta, lower, upper)


@st.composite
def _offsets(draw: st.DrawFn):
    xyz = tuple(draw(_length) for _ in range(3))
    return xyz, (draw(_angle), draw(_pitch), draw(_angle))


@st.composite
def arms(draw: st.DrawFn, max_joints: int = 7) -> Arm:
    """Random arms: 1–7 joints, either convention and joint type, base and tool often at
    gimbal lock."""
    rows = tuple(draw(st.lists(_row(), min_size=1, max_size=max_joints)))
    convention = draw(st.sampled_from(("standard", "modified")))
    base = draw(st.one_of(st.none(), _offsets()))
    tool = draw(st.one_of(st.none(), _offsets()))
    return Arm("random", convention, rows, base, tool)
