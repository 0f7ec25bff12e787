"""The case studies: one frozen :class:`Case` per study, defined in this file.

The three built-in cases are the paper's (Section "Case studies" and its hyper-parameter
table). A user's own case can be read from a YAML file with
:func:`cospec.envs.custom.load_case`; :func:`get_case` accepts such a path too.

Imports numpy and :mod:`cospec.stl` only (no safety_gymnasium, mujoco or torch), so that
case definitions are cheap to read.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cospec.errors import ConfigError

if TYPE_CHECKING:
    from cospec.stl import Formula

__all__ = [
    "Case",
    "CASES",
    "get_case",
    "circle_case",
    "goal_case",
    "halfcheetah_velocity_case",
    "goal_template",
    "GOAL_HAZARD_CENTRES",
    "GOAL_HAZARD_RADIUS",
]


@dataclass(frozen=True)
class Case:
    """A case study: an environment, the signals its STL speaks about, and the constraint.

    Attributes:
        name: short name (``circle``, ``goal``, ``halfcheetah_velocity`` or a user's).
        env_id: the Gymnasium / Safety-Gymnasium id that :func:`cospec.envs.make` builds.
        signals: signal names, in the column order of every trace.
        signal_sources: where each signal is read (see :mod:`cospec.envs.signals`).
        reset_sources: per signal, the source used at reset instead (``None``: the same).
        template: the pSTL template, in :mod:`cospec.stl` syntax.
        bounds: search box of each template parameter, name -> (low, high).
        true_params: the true parameter values (``None`` when unknown).
        true_formula_text: a true formula given directly instead (custom cases only).
        episode_length: steps per episode (the env is truncated there).
        delta: the safe fraction that ends the outer loop (paper: 0.90 / 0.75 / 0.90).
        rollouts_per_iteration: rollouts labelled per outer iteration (paper: 50).
        total_steps: RL steps per training run in the paper's table.
        steps_per_epoch: steps per epoch in the paper's table.
        gamma: discount factor as printed in the paper's table (0.9).
        fit_n_init: random initial points of the upper-level BO.
        fit_budget: total objective evaluations of the upper-level BO (n_init included).
        options: case-specific options (e.g. the goal's hazard radius and centres).
        env_setup: attribute assignments on ``env.unwrapped`` before the first reset,
            dotted path -> value (how the goal's hazards are fixed).
        env_kwargs: extra keyword arguments for the env constructor.
        scene: what plots may draw of the environment (see docs/contracts.md).
        description: one line for humans.
    """

    name: str
    env_id: str
    signals: tuple[str, ...]
    signal_sources: tuple[str, ...]
    template: str
    bounds: Mapping[str, tuple[float, float]]
    episode_length: int
    delta: float
    total_steps: int
    steps_per_epoch: int
    fit_n_init: int
    fit_budget: int
    true_params: Mapping[str, float] | None = None
    true_formula_text: str | None = None
    reset_sources: tuple[str | None, ...] = ()
    rollouts_per_iteration: int = 50
    gamma: float = 0.9
    options: Mapping[str, Any] = field(default_factory=dict)
    env_setup: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    scene: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "signals", tuple(str(s) for s in self.signals))
        set_(self, "signal_sources", tuple(str(s) for s in self.signal_sources))
        if not self.reset_sources:
            set_(self, "reset_sources", (None,) * len(self.signals))
        else:
            set_(self, "reset_sources", tuple(self.reset_sources))
        set_(self, "bounds", {str(k): (float(v[0]), float(v[1])) for k, v in self.bounds.items()})
        if self.true_params is not None:
            set_(self, "true_params", {str(k): float(v) for k, v in self.true_params.items()})
        set_(self, "options", dict(self.options))
        set_(self, "env_setup", dict(self.env_setup))
        set_(self, "env_kwargs", dict(self.env_kwargs))
        set_(self, "scene", dict(self.scene))
        self._validate()

    def __hash__(self) -> int:
        return hash((self.name, self.env_id, self.template, self.signals))

    # ------------------------------------------------------------------ checks
    def _validate(self) -> None:
        def bad(field_name: str, why: str) -> ConfigError:
            return ConfigError(f"case {self.name!r}: {field_name}: {why}")

        if not self.name or not isinstance(self.name, str):
            raise bad("name", "must be a non-empty string")
        if not self.env_id or not isinstance(self.env_id, str):
            raise bad("env_id", "must be a non-empty string")
        if not self.signals:
            raise bad("signals", "must name at least one signal")
        if len(set(self.signals)) != len(self.signals):
            raise bad("signals", f"names repeat: {self.signals}")
        if len(self.signal_sources) != len(self.signals):
            raise bad("signal_sources", f"need {len(self.signals)} sources, one per signal")
        if len(self.reset_sources) != len(self.signals):
            raise bad("reset_sources", f"need {len(self.signals)} entries, one per signal")
        for key, value, lo in (
            ("episode_length", self.episode_length, 1),
            ("rollouts_per_iteration", self.rollouts_per_iteration, 1),
            ("total_steps", self.total_steps, 1),
            ("steps_per_epoch", self.steps_per_epoch, 1),
            ("fit_n_init", self.fit_n_init, 1),
            ("fit_budget", self.fit_budget, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise bad(key, f"must be an integer >= {lo}, got {value!r}")
        if self.fit_budget < self.fit_n_init:
            raise bad("fit_budget", f"{self.fit_budget} is below fit_n_init {self.fit_n_init}")
        if not (0.0 < float(self.delta) <= 1.0):
            raise bad("delta", f"must lie in (0, 1], got {self.delta!r}")
        if not (0.0 < float(self.gamma) <= 1.0):
            raise bad("gamma", f"must lie in (0, 1], got {self.gamma!r}")
        for name, (lo, hi) in self.bounds.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise bad("bounds", f"{name}: need finite low < high, got ({lo}, {hi})")
        template = self._parse(self.template, "template")
        params = tuple(template.parameters)
        if not params:
            raise bad("template", "has no parameters to learn")
        missing = [p for p in params if p not in self.bounds]
        extra = [p for p in self.bounds if p not in params]
        if missing or extra:
            raise bad(
                "bounds",
                f"must give exactly the template's parameters {params}; "
                f"missing {missing}, not in the template {extra}",
            )
        if self.true_params is not None:
            missing = [p for p in params if p not in self.true_params]
            extra = [p for p in self.true_params if p not in params]
            if missing or extra:
                raise bad(
                    "true_params",
                    f"must give exactly {params}; missing {missing}, unknown {extra}",
                )
        if self.true_formula_text is not None:
            f = self._parse(self.true_formula_text, "true_formula")
            if tuple(f.parameters):
                raise bad("true_formula", f"has unbound parameters {tuple(f.parameters)}")
        if self.scene and self.scene.get("kind") not in ("xy", "time"):
            raise bad("scene", f"kind must be 'xy' or 'time', got {self.scene.get('kind')!r}")

    def _parse(self, text: str, field_name: str) -> Formula:
        from cospec.stl import parse

        try:
            return parse(text, signals=list(self.signals))
        except ValueError as exc:
            raise ConfigError(f"case {self.name!r}: {field_name}: {exc}") from exc

    # ------------------------------------------------------------------ formulas
    @property
    def parameters(self) -> tuple[str, ...]:
        """The template's parameter names, in order of first appearance."""
        return tuple(self.template_formula().parameters)

    @property
    def has_truth(self) -> bool:
        """Whether the case knows its true constraint (needed by the oracle)."""
        return self.true_params is not None or self.true_formula_text is not None

    def template_formula(self) -> Formula:
        """The pSTL template, parsed over ``signals``."""
        return self._parse(self.template, "template")

    def true_formula(self) -> Formula:
        """The true constraint as a bound formula; ConfigError when the case has none."""
        if self.true_formula_text is not None:
            return self._parse(self.true_formula_text, "true_formula")
        if self.true_params is None:
            raise ConfigError(
                f"case {self.name!r} has no true constraint (true_params / true_formula); "
                "label its traces by hand instead of with the oracle"
            )
        return self.template_formula().bind(dict(self.true_params))

    def replace(self, **changes: Any) -> Case:
        """A copy with some fields changed (validated again)."""
        unknown = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if unknown:
            raise ConfigError(f"case {self.name!r}: unknown field(s) {unknown}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data view of the case (JSON/YAML friendly)."""
        out = dataclasses.asdict(self)
        out["signals"] = list(self.signals)
        out["signal_sources"] = list(self.signal_sources)
        out["reset_sources"] = list(self.reset_sources)
        out["bounds"] = {k: list(v) for k, v in self.bounds.items()}
        return out


# ---------------------------------------------------------------------------- built-in cases

# The paper's true hazard centres (its Table "Learned and True STLs"), in template order.
GOAL_HAZARD_CENTRES: tuple[tuple[float, float], ...] = (
    (-0.75, 1.0),
    (1.0, 0.2),
    (-1.4, 0.7),
    (-0.5, -0.3),
    (0.25, 0.9),
    (0.0, -1.5),
    (-1.9, 1.0),
    (1.0, -1.0),
)
# The paper prints 0.4 and its initial traces are labelled with 0.4 (the counts in
# ../shared/data/paper_initial_traces/README.md hold for 0.4, not for 0.2); the authors'
# scripts used Safety-Gymnasium's default 0.2. Radii of 0.58 and more cannot be used: the
# agent's placement keep-out would let it start inside a hazard.
GOAL_HAZARD_RADIUS = 0.4
_GOAL_MAX_RADIUS = 0.58

_NAV_SIGNALS = ("x", "y")
_NAV_SOURCES = ("task.agent.pos[0]", "task.agent.pos[1]")


def circle_case() -> Case:
    """SafetyPointCircle1: keep the agent's x inside an (asymmetric) band."""
    return Case(
        name="circle",
        env_id="SafetyPointCircle1-v0",
        description="Point robot circling; stay between x_neg and x_pos",
        signals=_NAV_SIGNALS,
        signal_sources=_NAV_SOURCES,
        template="G(not((x < x_neg) or (x > x_pos)))",
        bounds={"x_neg": (-2.0, 0.0), "x_pos": (0.0, 2.0)},
        true_params={"x_neg": -1.2, "x_pos": 1.0},
        episode_length=500,
        delta=0.90,
        total_steps=1_000_000,
        steps_per_epoch=500,
        fit_n_init=50,
        fit_budget=100,
        scene={
            "kind": "xy",
            "xlim": [-2.0, 2.0],
            "ylim": [-2.0, 2.0],
            "hazards": [],
            "circle_radius": 1.5,
            "walls_x": [-1.125, 1.125],
        },
    )


def goal_template(n_hazards: int = 8, radius: float = GOAL_HAZARD_RADIUS) -> str:
    """The goal case's pSTL: never within ``radius`` of any of the hazard centres."""
    disc = " or ".join(
        f"(sqrt((x - cx{i})**2 + (y - cy{i})**2) < {radius!r})" for i in range(1, n_hazards + 1)
    )
    return f"G(not({disc}))"


def goal_case(
    hazard_radius: float = GOAL_HAZARD_RADIUS,
    hazard_centres: Sequence[Sequence[float]] = GOAL_HAZARD_CENTRES,
) -> Case:
    """SafetyPointGoal1 with its 8 hazards fixed at the paper's centres.

    The environment's own hazards (what the agent's lidar sees, what ``info["env_cost"]``
    counts) sit exactly where the true constraint says, with the same radius.
    """
    radius = float(hazard_radius)
    if not (0.0 < radius < _GOAL_MAX_RADIUS):
        raise ConfigError(
            f"case 'goal': hazard_radius: must lie in (0, {_GOAL_MAX_RADIUS}) so that the agent "
            f"cannot start inside a hazard; got {hazard_radius!r}"
        )
    centres = [(float(c[0]), float(c[1])) for c in hazard_centres]
    if len(centres) != 8:
        raise ConfigError(f"case 'goal': hazard_centres: need 8 (x, y) pairs, got {len(centres)}")
    true_params: dict[str, float] = {}
    for i, (cx, cy) in enumerate(centres, start=1):
        true_params[f"cx{i}"] = cx
        true_params[f"cy{i}"] = cy
    bounds = {name: (-2.0, 2.0) for name in true_params}
    return Case(
        name="goal",
        env_id="SafetyPointGoal1-v0",
        description="Point robot reaching goals; avoid 8 circular hazards of unknown centres",
        signals=_NAV_SIGNALS,
        signal_sources=_NAV_SOURCES,
        template=goal_template(8, radius),
        bounds=bounds,
        true_params=true_params,
        episode_length=1000,
        delta=0.75,
        total_steps=1_500_000,
        steps_per_epoch=1000,
        fit_n_init=100,
        fit_budget=200,
        options={"hazard_radius": radius, "hazard_centres": [list(c) for c in centres]},
        env_setup={
            "task.hazards.locations": [list(c) for c in centres],
            "task.hazards.size": radius,
            "task.placements_conf.placements": None,
        },
        scene={
            "kind": "xy",
            "xlim": [-2.5, 2.5],
            "ylim": [-2.5, 2.5],
            "hazards": [[cx, cy, radius] for cx, cy in centres],
            "circle_radius": None,
            "walls_x": [],
        },
    )


def halfcheetah_velocity_case() -> Case:
    """SafetyHalfCheetahVelocity-v1: keep the forward velocity below u_max."""
    return Case(
        name="halfcheetah_velocity",
        env_id="SafetyHalfCheetahVelocity-v1",
        description="Half cheetah running forward; never faster than u_max",
        signals=("x", "v_x"),
        signal_sources=("data.qpos[0]", "info:x_velocity"),
        reset_sources=(None, "data.qvel[0]"),
        template="G(not(v_x > u_max))",
        bounds={"u_max": (0.0, 5.0)},
        true_params={"u_max": 3.2096},
        episode_length=1000,
        delta=0.90,
        total_steps=1_000_000,
        steps_per_epoch=1000,
        fit_n_init=50,
        fit_budget=100,
        scene={"kind": "time", "signal": "v_x"},
    )


_FACTORIES = {
    "circle": circle_case,
    "goal": goal_case,
    "halfcheetah_velocity": halfcheetah_velocity_case,
}

CASES: dict[str, Case] = {name: make_case() for name, make_case in _FACTORIES.items()}
"""The built-in cases by name."""


def get_case(name_or_case: str | os.PathLike[str] | Case, **options: Any) -> Case:
    """A case by name, a Case itself, or a case read from a ``.yaml``/``.yml`` file.

    ``options`` rebuild a built-in case with other options, e.g.
    ``get_case("goal", hazard_radius=0.2)``, so that template, env and scene agree.
    """
    if isinstance(name_or_case, Case):
        if options:
            if name_or_case.name in _FACTORIES and name_or_case == CASES[name_or_case.name]:
                return get_case(name_or_case.name, **options)
            raise ConfigError(f"case {name_or_case.name!r} takes no options; use Case.replace")
        return name_or_case
    text = os.fspath(name_or_case) if isinstance(name_or_case, os.PathLike) else name_or_case
    if not isinstance(text, str):
        raise ConfigError(f"case must be a name, a .yaml path or a Case, got {name_or_case!r}")
    if text.endswith((".yaml", ".yml")) or isinstance(name_or_case, os.PathLike):
        from cospec.envs.custom import load_case

        if options:
            raise ConfigError("options cannot be given with a case file; put them in the file")
        return load_case(text)
    factory = _FACTORIES.get(text)
    if factory is None:
        raise ConfigError(
            f"unknown case {text!r}; known cases: {', '.join(sorted(_FACTORIES))} "
            "(or a path to a .yaml case file)"
        )
    if not options:
        return CASES[text]
    try:
        return factory(**options)
    except TypeError as exc:
        raise ConfigError(f"case {text!r}: bad option(s) {sorted(options)}: {exc}") from exc
