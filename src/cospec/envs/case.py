"""The :class:`Case` record: one case study's environment, signals, constraint and run settings.

Imports numpy and :mod:`cospec.stl` only (no safety_gymnasium, mujoco or torch), so that
case definitions are cheap to read. The built-in cases are in :mod:`cospec.envs.cases`, a user's
YAML cases are read by :mod:`cospec.envs.custom`; both build this record.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cospec.errors import ConfigError

if TYPE_CHECKING:
    from cospec.stl import Formula

__all__ = ["Case", "PRESET_NAMES", "PRESET_SECTIONS", "FIT_METHODS"]

PRESET_NAMES = ("quick", "standard", "paper")
# "rl": TD3Config fields (cospec.rl.preset); "loop": LoopSettings fields (cospec.loop.settings_for)
PRESET_SECTIONS = ("rl", "loop")
FIT_METHODS = ("bo", "bo_blocks", "random")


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
        fit_method: the upper-level optimiser the loop uses (``bo``, ``bo_blocks``, ``random``).
        presets: how the case is run under each preset: preset name (``quick``, ``standard``,
            ``paper``) -> section (``rl``: TD3Config fields; ``loop``: LoopSettings fields such
            as ``first_steps``) -> value. They override the preset's generic values.
        options: case-specific options (e.g. the goal's hazard radius and centres).
        env_setup: attribute assignments on ``env.unwrapped`` before the first reset,
            dotted path -> value (how the goal's hazards are fixed).
        env_kwargs: extra keyword arguments for the env constructor.
        scene: what plots may draw of the environment (see docs/contracts.md).
        description: one line for humans.
        source: the YAML file the case was read from (absolute path; None for cases built in
            Python): how an agent names the case so that it can rebuild its env. Not compared,
            and dropped by :meth:`replace` (a changed case is no longer the file's).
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
    fit_method: str = "bo"
    presets: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)
    source: str | None = field(default=None, compare=False)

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
        set_(
            self,
            "presets",
            {
                str(p): {str(sec): dict(vals) for sec, vals in dict(sections).items()}
                for p, sections in dict(self.presets).items()
            },
        )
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
        if self.fit_method not in FIT_METHODS:
            raise bad("fit_method", f"must be one of {FIT_METHODS}, got {self.fit_method!r}")
        for preset, sections in self.presets.items():
            if preset not in PRESET_NAMES:
                raise bad("presets", f"unknown preset {preset!r}; known: {PRESET_NAMES}")
            for section in sections:
                if section not in PRESET_SECTIONS:
                    raise bad(
                        f"presets.{preset}",
                        f"unknown section {section!r}; known: {PRESET_SECTIONS}",
                    )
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

    def preset_settings(self, preset: str, section: str) -> dict[str, Any]:
        """This case's own values for ``section`` (``rl`` or ``loop``) of ``preset`` (may be {})."""
        return dict(self.presets.get(preset, {}).get(section, {}))

    def replace(self, **changes: Any) -> Case:
        """A copy with some fields changed (validated again)."""
        unknown = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if unknown:
            raise ConfigError(f"case {self.name!r}: unknown field(s) {unknown}")
        changes.setdefault("source", None)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data view of the case (JSON/YAML friendly)."""
        out = dataclasses.asdict(self)
        del out["source"]  # where it was read from, not what it is
        out["signals"] = list(self.signals)
        out["signal_sources"] = list(self.signal_sources)
        out["reset_sources"] = list(self.reset_sources)
        out["bounds"] = {k: list(v) for k, v in self.bounds.items()}
        return out
