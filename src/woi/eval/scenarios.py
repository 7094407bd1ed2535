"""Evaluation scenarios of the paper (§4, Table 2): the friction field under the robot's path.

A scenario is a list of friction segments along +x, measured from the robot's start position (the
base position at reset). The paper's suite is six uniform surfaces and two transitions that start
on μ = 1.0 and change μ once the robot has travelled 0.5 m.

Names (also what the command line accepts):

    "mu=0.3"          uniform μ = 0.3
    "1.0->0.1"        μ = 1.0, then μ = 0.1 from x = 0.5 m (the paper's transition distance)
    "0.8->0.2@1.5"    μ = 0.8, then μ = 0.2 from x = 1.5 m
    "paper"           the eight scenarios of Table 2; "uniform" / "transitions" for either half

The env consumes ``Scenario.friction_segments()``; ``Scenario.mu_at(x)`` gives the same field as a
function, for reference curves (μ_contact in plots) and for tests.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass

import numpy as np

# μ the evaluator accepts at all: MuJoCo takes any μ ≥ 0, but above 2 no real floor exists and a
# typo (e.g. "mu=10") is far more likely than intent.
MU_VALID_RANGE = (0.0, 2.0)
# WoI's training range (paper Table 1, R_friction); outside it the policy is extrapolating.
MU_TRAINING_RANGE = (0.1, 1.0)
# The paper's transition point: "encounters a friction change after traveling 0.5m" (Table 2).
PAPER_TRANSITION_DISTANCE_M = 0.5

PAPER_UNIFORM_MUS = (0.1, 0.2, 0.3, 0.5, 0.8, 1.0)
PAPER_TRANSITIONS = ((1.0, 0.1), (1.0, 0.3))


class ScenarioError(ValueError):
    """A scenario name or value that cannot be evaluated."""


class ScenarioRangeWarning(UserWarning):
    """μ outside the policy's training range: allowed, but the policy extrapolates."""


def _fmt(value: float) -> str:
    """Shortest round-trip text for a μ or distance, keeping one decimal ("1.0", not "1")."""
    return repr(float(value))


def check_mu(mu: float, where: str = "") -> float:
    """Validate one friction coefficient; raise on out-of-range, warn outside the training range."""
    label = f" in scenario {where!r}" if where else ""
    try:
        mu = float(mu)
    except (TypeError, ValueError):
        raise ScenarioError(f"friction coefficient {mu!r}{label} is not a number") from None
    if not math.isfinite(mu) or not (MU_VALID_RANGE[0] <= mu <= MU_VALID_RANGE[1]):
        raise ScenarioError(
            f"friction coefficient mu={mu}{label} is outside the accepted range "
            f"[{MU_VALID_RANGE[0]}, {MU_VALID_RANGE[1]}]"
        )
    if not (MU_TRAINING_RANGE[0] <= mu <= MU_TRAINING_RANGE[1]):
        warnings.warn(
            f"mu={mu}{label} is outside WoI's training range "
            f"[{MU_TRAINING_RANGE[0]}, {MU_TRAINING_RANGE[1]}]; the policy will be extrapolating",
            ScenarioRangeWarning,
            stacklevel=3,
        )
    return mu


@dataclass(frozen=True)
class Scenario:
    """A friction field along +x relative to the robot's start.

    ``mus[k]`` holds on ``[boundaries[k-1], boundaries[k])`` with ``boundaries[-1] = -inf`` and
    ``boundaries[len] = +inf`` implied, so ``len(boundaries) == len(mus) - 1``. A uniform surface has
    one μ and no boundary; the paper's transitions have two μ and one boundary at 0.5 m.
    """

    name: str
    mus: tuple[float, ...]
    boundaries: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.mus) == 0:
            raise ScenarioError(f"scenario {self.name!r} has no friction value")
        if len(self.boundaries) != len(self.mus) - 1:
            raise ScenarioError(
                f"scenario {self.name!r}: {len(self.mus)} friction values need "
                f"{len(self.mus) - 1} boundaries, got {len(self.boundaries)}"
            )
        for b in self.boundaries:
            if not math.isfinite(b) or b < 0.0:
                raise ScenarioError(
                    f"scenario {self.name!r}: transition distance {b} m must be a finite, "
                    "non-negative distance from the start"
                )
        if any(b1 <= b0 for b0, b1 in zip(self.boundaries, self.boundaries[1:])):
            raise ScenarioError(
                f"scenario {self.name!r}: transition distances {self.boundaries} must increase"
            )
        for mu in self.mus:
            check_mu(mu, self.name)

    @classmethod
    def uniform(cls, mu: float) -> Scenario:
        return cls(name=f"mu={_fmt(mu)}", mus=(float(mu),))

    @classmethod
    def transition(
        cls, mu_start: float, mu_end: float, at: float = PAPER_TRANSITION_DISTANCE_M
    ) -> Scenario:
        name = f"{_fmt(mu_start)}->{_fmt(mu_end)}"
        if float(at) != PAPER_TRANSITION_DISTANCE_M:
            name += f"@{_fmt(at)}"
        return cls(name=name, mus=(float(mu_start), float(mu_end)), boundaries=(float(at),))

    @property
    def is_transition(self) -> bool:
        return len(self.mus) > 1

    def friction_segments(self) -> list[tuple[float, float, float]]:
        """``[(x_start, x_end, mu), ...]`` along +x from the robot's start; first x_start = -inf,
        last x_end = +inf (the robot may step back, and the floor must extend past the target)."""
        edges = (-math.inf, *self.boundaries, math.inf)
        return [(edges[k], edges[k + 1], self.mus[k]) for k in range(len(self.mus))]

    def mu_at(self, x: np.ndarray | float) -> np.ndarray:
        """μ under a point at distance ``x`` (m, along +x from the start); vectorised."""
        x = np.asarray(x, dtype=float)
        index = np.searchsorted(np.asarray(self.boundaries, dtype=float), x, side="right")
        return np.asarray(self.mus, dtype=float)[index]

    def tile_mus(self, tile_edges: np.ndarray, start_x: np.ndarray | float = 0.0) -> np.ndarray:
        """μ of each floor tile for robots starting at world ``start_x`` (scalar or (N,)), for a floor
        of tiles along +x with world edges ``tile_edges`` (n_tiles + 1,): each tile takes the μ at
        its centre, so a transition lands on the tile edge nearest to it (see
        ``boundary_offset``). Returns (n_tiles,) for a scalar start, else (N, n_tiles)."""
        edges = np.asarray(tile_edges, dtype=float)
        if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
            raise ScenarioError(f"tile_edges must be increasing x positions, got shape {edges.shape}")
        centres = (edges[:-1] + edges[1:]) / 2
        start = np.asarray(start_x, dtype=float)
        return self.mu_at(centres - start[..., None])

    def boundary_offset(self, tile_edges: np.ndarray, start_x: np.ndarray | float = 0.0) -> np.ndarray:
        """Largest distance (m) between a transition of this scenario and the tile edge that
        ``tile_mus`` puts it on, per start (0 for a uniform surface). A runner that starts robots
        off the tile grid should check this against its tolerance."""
        edges = np.asarray(tile_edges, dtype=float)
        start = np.asarray(start_x, dtype=float)
        if not self.boundaries:
            return np.zeros(start.shape)
        world = np.asarray(self.boundaries)[None, :] + start.reshape(-1, 1)  # (S, B)
        gap = np.abs(world[..., None] - edges[None, None, :]).min(axis=-1).max(axis=-1)
        return gap.reshape(start.shape)


def paper_scenarios(which: str = "paper") -> list[Scenario]:
    """The paper's Table 2 suite (``"paper"``), or its ``"uniform"`` / ``"transitions"`` half."""
    uniform = [Scenario.uniform(mu) for mu in PAPER_UNIFORM_MUS]
    transitions = [Scenario.transition(a, b) for a, b in PAPER_TRANSITIONS]
    groups = {"paper": uniform + transitions, "uniform": uniform, "transitions": transitions}
    if which not in groups:
        raise ScenarioError(f"unknown scenario group {which!r}; known: {sorted(groups)}")
    return groups[which]


PAPER_SCENARIO_NAMES = tuple(s.name for s in paper_scenarios())

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_UNIFORM_RE = re.compile(rf"^(?:mu\s*=\s*)({_NUMBER})$")
_TRANSITION_RE = re.compile(rf"^({_NUMBER})\s*->\s*({_NUMBER})(?:\s*@\s*({_NUMBER})\s*m?)?$")

_SYNTAX_HELP = (
    "expected 'mu=<μ>' (e.g. 'mu=0.4'), '<μ0>-><μ1>' (change after "
    f"{PAPER_TRANSITION_DISTANCE_M} m, e.g. '1.0->0.1'), '<μ0>-><μ1>@<metres>' "
    "(e.g. '0.8->0.2@1.5'), or a group: 'paper', 'uniform', 'transitions'"
)


def parse_scenario(text: str) -> Scenario:
    """Parse one scenario name (see the module docstring for the syntax)."""
    raw = text
    text = text.strip()
    m = _UNIFORM_RE.match(text)
    if m:
        return Scenario.uniform(float(m.group(1)))
    m = _TRANSITION_RE.match(text)
    if m:
        at = PAPER_TRANSITION_DISTANCE_M if m.group(3) is None else float(m.group(3))
        if at < 0:
            raise ScenarioError(
                f"scenario {raw!r}: transition distance {at} m is negative; it is the distance "
                "from the start after which μ changes"
            )
        return Scenario.transition(float(m.group(1)), float(m.group(2)), at)
    raise ScenarioError(f"unknown scenario {raw!r}: {_SYNTAX_HELP}")


def parse_scenarios(items: str | list[str] | tuple[str, ...]) -> list[Scenario]:
    """Parse a list of names (or one comma-separated string); groups expand; duplicates dropped."""
    if isinstance(items, str):
        items = [items]
    names = [part.strip() for item in items for part in item.split(",") if part.strip()]
    if not names:
        raise ScenarioError(f"no scenario given: {_SYNTAX_HELP}")
    out: list[Scenario] = []
    seen: set[str] = set()
    for name in names:
        parsed = paper_scenarios(name) if name in ("paper", "uniform", "transitions") else [
            parse_scenario(name)
        ]
        for scenario in parsed:
            if scenario.name not in seen:
                seen.add(scenario.name)
                out.append(scenario)
    return out
