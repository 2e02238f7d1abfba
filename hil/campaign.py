"""Campaigns: many lockstep runs of one scenario, varied along axes, per named variant.

A campaign file (configs/campaigns/*.yaml, docs/campaigns.md) names a base scenario, base
overrides, optionally a generated mission set (hil/missions.py), the axes to vary, the
sampling (grid or random) and the variants. Every run is that scenario plus a list of
`--set key=value` overrides, in this order (a later one wins):

    campaign `sets:`, mission overrides, command-line `--set`, axis values, variant overrides

so each run can be rerun alone with `hil run SCENARIO --lockstep --set ...` (the command is
recorded for each run). A run's key is a hash of its scenario path and overrides: the same
run has the same key in every invocation, which is what resuming relies on.

Axes (`axes: {dotted.key: SPEC}`):
- a list: explicit values. Grid: every value; random: one drawn per sample.
- `{range: [first, last]}`: the integers first..last. Grid: every value; random: sample i
  takes value i (cycling), so N samples of `seed: {range: [1, N]}` use each seed once.
- `{uniform: [low, high]}`: a float drawn per sample (grid: per grid point), 6 significant digits.
- the mission set (`missions: {generated: {...}}`) is the axis `mission`, a range over its
  missions: grid takes every mission, random takes mission i mod count.
Draws for sample i come from `np.random.default_rng([sampling.seed, i])`: sample i is the
same whatever the count, so a campaign can be extended without changing its first runs.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np
import yaml

from autopilot.configio import ConfigError, from_mapping, load_yaml, parse_sets, yaml_load
from hil.missions import MissionSetParams, float_text, generate_missions, mission_overrides

ROOT = Path(__file__).resolve().parents[1]      # the checkout; run paths are relative to it
MISSION_AXIS = "mission"
DEFAULT_REPORT_METRICS = ("max_overshoot_m", "xte_rms_m", "xte_max_m", "rudder_saturated_fraction",
                          "rudder_rms_deg", "waypoints_reached", "sim_time_s")


@dataclass(frozen=True)
class SamplingParams:
    mode: Literal["grid", "random"] = "grid"
    count: int | None = None          # random: number of samples (required); grid: unused
    seed: int = 1                     # seeds the draws of uniform axes (and list axes in random)

    def __post_init__(self) -> None:
        if self.mode == "random" and (self.count is None or self.count < 1):
            raise ConfigError("sampling.count: random sampling needs count >= 1")
        if self.mode == "grid" and self.count is not None:
            raise ConfigError("sampling.count: only for mode: random (a grid's size is its axes')")


@dataclass(frozen=True)
class MissionsSection:
    generated: MissionSetParams       # hil/missions.py


@dataclass(frozen=True)
class ReportParams:
    metrics: tuple[str, ...] = DEFAULT_REPORT_METRICS   # summary table and figure columns


@dataclass(frozen=True)
class CampaignFile:
    """The campaign YAML as written (see module doc); `plan_campaign` expands it."""

    scenario: str                                  # relative to the campaign file
    name: str = ""
    description: str = ""
    sets: Any = None                               # overrides for every run (list/mapping)
    variants: dict[str, Any] = field(default_factory=lambda: {"default": []})
    axes: dict[str, Any] = field(default_factory=dict)
    missions: MissionsSection | None = None
    sampling: SamplingParams = field(default_factory=SamplingParams)
    report: ReportParams = field(default_factory=ReportParams)


@dataclass(frozen=True)
class Axis:
    key: str                                       # dotted scenario key, or MISSION_AXIS
    kind: Literal["list", "range", "uniform"]
    values: tuple[Any, ...]                        # list/range: the values; uniform: (low, high)


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run (small and picklable)."""

    key: str
    scenario: str                  # relative to the checkout (ROOT) if inside it, else absolute
    sets: tuple[str, ...]          # `key=value` strings, applied in order


@dataclass(frozen=True)
class PlannedRun:
    task: RunTask
    sample: int                                    # index of the sample (grid point)
    variant: str
    axes: tuple[tuple[str, Any], ...]              # (axis key, value) of this sample
    command: str                                   # the rerun command, from the checkout

    @property
    def key(self) -> str:
        return self.task.key


@dataclass(frozen=True)
class CampaignPlan:
    name: str
    source: str                                    # the campaign file
    scenario: str                                  # as in RunTask.scenario
    variants: tuple[str, ...]
    axis_keys: tuple[str, ...]
    runs: tuple[PlannedRun, ...]
    report_metrics: tuple[str, ...]


def format_value(value: Any, nested: bool = False) -> str:
    """A value as `--set` text that parse_sets reads back to the same value (YAML flow style).

    Top-level strings stay plain where YAML reads them back unchanged (`ilos`), others and
    strings inside lists and mappings are quoted; floats keep a dot (float_text).
    """
    if isinstance(value, str):
        if nested:
            return json.dumps(value)
        try:
            plain = yaml_load(value) == value
        except yaml.YAMLError:
            plain = False
        return value if plain and value.strip() == value and "," not in value else json.dumps(value)
    if isinstance(value, float):
        return float_text(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_value(v, True) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {format_value(v, True)}"
                               for k, v in value.items()) + "}"
    return json.dumps(value)            # int, bool, None


def _override_list(spec: Any, where: str) -> list[str]:
    """Overrides given as a `k=v` string, a list of them, or a {key: value} mapping -> strings."""
    if spec is None:
        return []
    if isinstance(spec, str):
        spec = [spec]
    if isinstance(spec, dict):
        return [f"{k}={format_value(v)}" for k, v in spec.items()]
    if not isinstance(spec, list) or not all(isinstance(s, str) for s in spec):
        raise ConfigError(f"{where}: expected key=value strings or a {{key: value}} mapping")
    parse_sets(spec)                               # raises a ConfigError naming the bad item
    return [s.strip() for s in spec]


def _ordered_pair(arg: Any, types: tuple[type, ...]) -> bool:
    """True for [low, high] with both of `types` (bools excluded) and low <= high."""
    return (isinstance(arg, list) and len(arg) == 2
            and all(isinstance(a, types) and not isinstance(a, bool) for a in arg)
            and arg[0] <= arg[1])


def _axis(key: str, spec: Any, where: str) -> Axis:
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: empty list")
        return Axis(key, "list", tuple(spec))
    if isinstance(spec, dict) and len(spec) == 1:
        (kind, arg), = spec.items()
        if kind == "range" and _ordered_pair(arg, (int,)):
            return Axis(key, "range", tuple(range(arg[0], arg[1] + 1)))
        if kind == "uniform" and _ordered_pair(arg, (int, float)):
            return Axis(key, "uniform", (float(arg[0]), float(arg[1])))
    raise ConfigError(f"{where}: expected a list of values, {{range: [first, last]}} (integers, "
                      f"first <= last) or {{uniform: [low, high]}}, got {spec!r}")


def _draw(axis: Axis, rng: np.random.Generator, i: int, random_mode: bool) -> Any:
    if axis.kind == "uniform":
        return float(f"{rng.uniform(*axis.values):.6g}")
    if axis.kind == "list" and random_mode:
        return axis.values[int(rng.integers(len(axis.values)))]
    return axis.values[i % len(axis.values)]          # range in random mode: the i-th value


def _samples(axes: list[Axis], sampling: SamplingParams) -> list[tuple[tuple[str, Any], ...]]:
    """(axis key, value) tuples, one per sample, in a stable order (see module doc)."""
    if sampling.mode == "random":
        out = []
        for i in range(sampling.count or 0):
            rng = np.random.default_rng([sampling.seed, i])
            out.append(tuple((a.key, _draw(a, rng, i, True)) for a in axes))
        return out
    discrete = [a for a in axes if a.kind != "uniform"]
    out = []
    for i, combo in enumerate(itertools.product(*[a.values for a in discrete])):
        fixed = dict(zip([a.key for a in discrete], combo))
        rng = np.random.default_rng([sampling.seed, i])
        out.append(tuple((a.key, fixed[a.key] if a.kind != "uniform" else _draw(a, rng, i, False))
                         for a in axes))
    return out


def run_key(scenario: str, sets: tuple[str, ...]) -> str:
    """Stable key of a run: hash of its scenario path and its overrides, 16 hex digits."""
    text = json.dumps({"scenario": scenario, "sets": list(sets)}, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def scenario_ref(path: Path) -> str:
    """A scenario path as runs carry it: relative to the checkout if inside it, else absolute."""
    p = path.resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return str(p)


def resolve_scenario(ref: str) -> Path:
    """A RunTask's scenario path on this machine (a worker has its own checkout: ROOT)."""
    p = Path(ref)
    return p if p.is_absolute() else ROOT / p


def rerun_command(scenario: str, sets: tuple[str, ...], out: str) -> str:
    """The shell command that reruns one run alone, from the checkout."""
    parts = [".venv/bin/hil", "run", scenario, "--lockstep", "--out", out]
    for s in sets:
        parts += ["--set", s]
    return shlex.join(parts)


def load_campaign(path: str | Path) -> CampaignFile:
    """Read and validate a campaign file.

    Raises:
        ConfigError: unknown key, wrong type, bad value (named with the file).
    """
    p = Path(path)
    return from_mapping(CampaignFile, load_yaml(p), f"{p}:")


def plan_campaign(path: str | Path, extra_sets: list[str] | None = None,
                  out_dir: str | Path = "out/campaign") -> CampaignPlan:
    """Expand a campaign file into its runs.

    Args:
        path: the campaign YAML. extra_sets: `--set` strings from the command line (after
            the mission overrides, before axes and variants). out_dir: the campaign's
            folder, named in the rerun commands (`OUT/rerun/KEY`).
    Raises:
        ConfigError: a bad campaign file, or two runs with identical overrides.
    """
    p = Path(path)
    spec = load_campaign(p)
    where = f"{p}:"
    scenario_path = (p.parent / spec.scenario).resolve()
    if not scenario_path.is_file():
        raise ConfigError(f"{where} scenario: no file {scenario_path}")
    scenario = scenario_ref(scenario_path)
    base = _override_list(spec.sets, f"{where} sets")
    extra = _override_list(list(extra_sets or []), "--set")
    if not spec.variants:
        raise ConfigError(f"{where} variants: need at least one")
    for name in spec.variants:
        # YAML reads a bare off / on / yes / no / 1 as a boolean or a number: a variant
        # named so would be labelled "False" or "1" in every table
        if not isinstance(name, str):
            raise ConfigError(f"{where} variants: the name {name!r} is not text (YAML read it as "
                              f"{type(name).__name__}); quote it, e.g. \"off\":")
    variants = {str(name): _override_list(v, f"{where} variants.{name}")
                for name, v in spec.variants.items()}
    axes = [_axis(str(k), v, f"{where} axes.{k}") for k, v in spec.axes.items()]
    if any(a.key == MISSION_AXIS for a in axes):
        raise ConfigError(f"{where} axes.{MISSION_AXIS}: reserved for the missions: section")
    missions = []
    if spec.missions is not None:
        missions = generate_missions(spec.missions.generated)
        axes.insert(0, Axis(MISSION_AXIS, "range", tuple(range(len(missions)))))

    runs: list[PlannedRun] = []
    seen: dict[str, tuple[int, str]] = {}
    for i, values in enumerate(_samples(axes, spec.sampling)):
        mission_sets: list[str] = []
        axis_sets: list[str] = []
        for key, value in values:
            if key == MISSION_AXIS:
                mission_sets = mission_overrides(missions[value])
            else:
                axis_sets.append(f"{key}={format_value(value)}")
        ordered = base + mission_sets + extra + axis_sets
        for name, vsets in variants.items():
            sets = tuple(ordered + vsets)
            key = run_key(scenario, sets)
            if key in seen:
                j, other = seen[key]
                raise ConfigError(f"{where} sample {i} variant {name} repeats sample {j} variant "
                                  f"{other} (identical overrides); use a {{range:}} axis for "
                                  "seeds or grid sampling")
            seen[key] = (i, name)
            cmd = rerun_command(scenario, sets, f"{Path(out_dir)}/rerun/{key}")
            runs.append(PlannedRun(RunTask(key, scenario, sets), i, name, values, cmd))
    return CampaignPlan(spec.name or p.stem, str(p), scenario, tuple(variants),
                        tuple(a.key for a in axes), tuple(runs), tuple(spec.report.metrics))


def select_runs(plan: CampaignPlan, missions: Sequence[int] | None = None,
                variants: Sequence[str] | None = None) -> CampaignPlan:
    """The plan with only the runs of these missions (axis `mission`) and variants.

    For scans and reruns of a part of a campaign (`hil campaign --missions 3,15
    --variants 'new default'`): the runs keep their keys, so a later run of the whole
    campaign into the same folder skips them.
    Raises:
        ConfigError: a mission or variant the plan does not have.
    """
    runs = plan.runs
    if missions is not None:
        if MISSION_AXIS not in plan.axis_keys:
            raise ConfigError(f"{plan.source}: --missions: the campaign has no missions: section")
        have = {dict(r.axes)[MISSION_AXIS] for r in runs}
        missing = sorted(set(missions) - have)
        if missing:
            raise ConfigError(f"{plan.source}: --missions: no mission {missing} (0..{max(have)})")
        wanted = set(missions)
        runs = tuple(r for r in runs if dict(r.axes)[MISSION_AXIS] in wanted)
    names = plan.variants
    if variants is not None:
        unknown = [v for v in variants if v not in plan.variants]
        if unknown:
            raise ConfigError(f"{plan.source}: --variants: no variant {unknown} (have {list(plan.variants)})")
        chosen = set(variants)
        names = tuple(v for v in plan.variants if v in chosen)
        runs = tuple(r for r in runs if r.variant in chosen)
    return CampaignPlan(plan.name, plan.source, plan.scenario, names, plan.axis_keys, runs,
                        plan.report_metrics)
