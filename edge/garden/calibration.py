"""Fit the simulator's free parameters to the real garden's day-60 measurements (Table II).

The target is the seed paper's Table II: per-type normalised coverage v_i(60), diversity
and coverage of cycle 1L (no pruning). The fit averages day-60 metrics over several
random seeds and seed placements of the paper's protocol (two plants of each of the ten
types on 1.5 x 1.5 m, 200 mL per plant each morning) and minimises the squared error with a
separable CMA-ES in numpy. Cycle 1R (rotary pruner, analytic policy) is held out for
validation, on seeds and placements the fit did not see.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from edge.garden.cuts import CutEffect
from edge.garden.cycle import CycleResult, Shares, run_cycle
from edge.garden.metrics import GardenMetrics
from edge.garden.placement import random_placement
from edge.garden.policy import Policy, PruningSchedule
from edge.garden.state import GardenState, Placement, load_placement
from edge.garden.types import (
    ParameterSet,
    parameter_set_doc,
    parameter_set_from_doc,
    plant_catalog,
)

TABLE_II_1L = {"kale": 0.158, "turnip": 0.085, "borage": 0.122, "swiss_chard": 0.105,
               "arugula": 0.098, "radicchio": 0.034, "red_lettuce": 0.000, "cilantro": 0.062,
               "green_lettuce": 0.028, "sorrel": 0.002}
TABLE_II_1L_TOTALS = {"diversity": 0.856, "coverage": 0.924}
TABLE_II_1R = {"kale": 0.102, "turnip": 0.043, "borage": 0.076, "swiss_chard": 0.102,
               "arugula": 0.121, "radicchio": 0.059, "red_lettuce": 0.057, "cilantro": 0.078,
               "green_lettuce": 0.095, "sorrel": 0.031}
TABLE_II_1R_TOTALS = {"diversity": 0.970, "coverage": 0.784, "prunes": 42, "sessions": 6}

Measure = Callable[[GardenState, int], GardenMetrics]
"""How a cycle's final garden is measured, from its state and the cycle's seed: by default
the simulator's own 1 cm disk canopy; the paper measured overhead images (the twin's
`drivers.sim.measure.label_map_metrics`). Module-level, so worker processes can run it."""


SPREAD_PATH = ("types", "spread_scale")
"""The free parameter that scales every type's spread (the sd of max radius, germination and
maturation days) from the base set's: how far one garden's plants of a type stray from the
type's means, which sets how far each garden's mix strays from the mean garden."""
SPREAD_KEYS = ("max_radius_cm", "germination_days", "maturation_days")


@dataclass(frozen=True)
class FreeParameter:
    """One fitted parameter: where it lives in the parameter set and its plausible range."""

    path: tuple[str, ...]  # e.g. ("types", "kale", "c1") or ("water", "soil_depth_cm")
    low: float
    high: float
    log: bool = False

    @property
    def name(self) -> str:
        return ".".join(self.path)

    @property
    def is_spread(self) -> bool:
        return self.path == SPREAD_PATH

    def to_value(self, u: float) -> float:
        """Map u in 0..1 onto the range (log-uniform when `log`)."""
        u = min(1.0, max(0.0, u))
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)

    def to_unit(self, value: float) -> float:
        if self.log:
            span = math.log(self.high) - math.log(self.low)
            return (math.log(value) - math.log(self.low)) / span
        return (value - self.low) / (self.high - self.low)


def free_parameters(base: ParameterSet) -> list[FreeParameter]:
    """Per type: c1, max radius, germination and maturation (means); one scale of every
    type's spreads (`SPREAD_PATH`); the water constants
    that the base's mechanics use (soil depth and irrigation radius not with AlphaGardenSim's
    doses, which add a fixed gain in fixed rings). Maturation may end up to 20 days later
    than the catalogue's: a fit from 10 pressed most types against that bound."""
    catalog = plant_catalog()
    out: list[FreeParameter] = []
    for t in catalog.types:
        g = base.growth(t.name)
        out += [
            FreeParameter(("types", t.name, "c1"), 0.02, 0.6, log=True),
            FreeParameter(("types", t.name, "max_radius_cm"), 0.6 * t.r_max_cm, 2.0 * t.r_max_cm),
            FreeParameter(("types", t.name, "germination_days"),
                          max(2.0, g.germination_days[0] - 4), g.germination_days[0] + 4),
            FreeParameter(("types", t.name, "maturation_days"),
                          g.maturation_days[0] - 10, g.maturation_days[0] + 20),
        ]
    if base.mechanics != "alphagarden":  # AlphaGardenSim's doses use neither
        out += [FreeParameter(("water", "soil_depth_cm"), 2.0, 30.0, log=True),
                FreeParameter(("water", "irrigation_outer_radius_cm"), 8.0, 25.0)]
    out.append(FreeParameter(("water", "evaporation_watered_vwc"), 0.001, 0.05, log=True))
    out.append(FreeParameter(SPREAD_PATH, 0.1, 1.5))
    return out


def apply(base: ParameterSet, space: Sequence[FreeParameter], values: Sequence[float],
          name: str = "calibrated", provenance: str = "") -> ParameterSet:
    """A copy of `base` with the free parameters set (means; spreads kept)."""
    doc = parameter_set_doc(base)
    for p, v in zip(space, values, strict=True):
        if p.is_spread:
            for t in doc["types"].values():
                for key in SPREAD_KEYS:
                    t[key] = (t[key][0], t[key][1] * v)
            continue
        node = doc
        for key in p.path[:-1]:
            node = node[key]
        leaf = p.path[-1]
        node[leaf] = (v, node[leaf][1]) if isinstance(node[leaf], (tuple, list)) else v
    doc["name"], doc["provenance"] = name, provenance or base.provenance
    return parameter_set_from_doc(doc, f"parameter set {name!r}")


def current_values(params: ParameterSet, space: Sequence[FreeParameter],
                   base: ParameterSet) -> list[float]:
    """The free parameters' values in `params`; the spread scale is its spreads over
    `base`'s, the set `apply` scales."""
    doc = parameter_set_doc(params)
    values = []
    for p in space:
        if p.is_spread:
            values.append(_spread_scale(params, base))
            continue
        node = doc
        for key in p.path:
            node = node[key]
        values.append(float(node[0] if isinstance(node, (tuple, list)) else node))
    return values


def _spread_scale(params: ParameterSet, base: ParameterSet) -> float:
    """Mean ratio of `params`' spreads to `base`'s (over the spreads `base` has)."""
    ratios = [getattr(params.types[n], key)[1] / getattr(b, key)[1]
              for n, b in base.types.items() for key in SPREAD_KEYS
              if getattr(b, key)[1] > 0]
    return float(np.mean(ratios)) if ratios else 1.0


def protocol_scenarios(count: int, seed: int = 0) -> list[tuple[Placement, int]]:
    """The paper's 20-plant placement plus random placements of its protocol, with seeds."""
    rng = np.random.default_rng(seed)
    names = plant_catalog().names
    out = [(load_placement("paper-20"), seed)]
    for k in range(1, count):
        out.append((random_placement(names, rng, name=f"protocol-{k}"), seed + k))
    return out


@dataclass(frozen=True)
class CycleSummary:
    """Day-final metrics averaged over scenarios."""

    normalised: dict[str, float]
    diversity: float
    coverage: float
    prunes: float
    sessions: float
    chosen_types: dict[str, float]
    worst_diversity: float = math.nan  # the lowest of the cycles
    worst_coverage: float = math.nan


def summarise(results: Sequence[CycleResult], placements: Sequence[Placement],
              finals: Sequence[GardenMetrics] | None = None) -> CycleSummary:
    """Day-final metrics averaged over the cycles: `finals` (one per cycle, as a `Measure`
    saw them) or else each cycle's own last-day disk metrics."""
    names = plant_catalog().names
    finals = list(finals) if finals is not None else [r.final for r in results]
    if len(finals) != len(results):
        raise ValueError(f"{len(finals)} final measurements for {len(results)} cycles")
    chosen: dict[str, float] = {}
    for r, pl in zip(results, placements, strict=True):
        for p in r.prunes:
            t = pl.plant(p.decision.plant_id).type
            chosen[t] = chosen.get(t, 0.0) + 1.0 / len(results)
    return CycleSummary(
        normalised={n: float(np.mean([m.normalised.get(n, 0.0) for m in finals]))
                    for n in names},
        diversity=float(np.mean([m.diversity for m in finals])),
        coverage=float(np.mean([m.coverage for m in finals])),
        prunes=float(np.mean([len(r.prunes) for r in results])),
        sessions=float(np.mean([r.prune_sessions for r in results])),
        chosen_types=chosen,
        worst_diversity=float(min(m.diversity for m in finals)),
        worst_coverage=float(min(m.coverage for m in finals)),
    )


def run_scenarios(params: ParameterSet, scenarios: Sequence[tuple[Placement, int]],
                  policy: Policy | None = None, days: int = 60, cut: CutEffect | None = None,
                  measure: Measure | None = None, shares: Shares | None = None
                  ) -> tuple[list[CycleResult], list[GardenMetrics]]:
    """Each scenario's cycle, pruning from day 30 every 5 days (over-representation judged
    on `shares`, default the disks'), and its day-`days` garden measured by `measure`
    (default: the simulator's disks)."""
    policy = policy or Policy()
    results = [run_cycle(pl, params, policy, seed=s, days=days,
                         schedule=PruningSchedule(30, 5, days), cut=cut, shares=shares)
               for pl, s in scenarios]
    if measure is None:
        return results, [r.final for r in results]
    finals = [measure(r.final_state, s) for r, (_, s) in zip(results, scenarios, strict=True)
              if r.final_state is not None]
    return results, finals


def evaluate(params: ParameterSet, scenarios: Sequence[tuple[Placement, int]],
             policy: Policy | None = None, days: int = 60,
             cut: CutEffect | None = None, measure: Measure | None = None,
             shares: Shares | None = None) -> CycleSummary:
    """Day-`days` metrics averaged over the scenarios, pruning from day 30 every 5 days
    (over-representation judged on `shares`, default the disks'); the final gardens
    measured by `measure` (default: the simulator's disks)."""
    results, finals = run_scenarios(params, scenarios, policy, days, cut, measure, shares)
    return summarise(results, [pl for pl, _ in scenarios], finals)


@dataclass(frozen=True)
class LossWeights:
    """How `loss_1l` weighs the fit.

    An error smaller than its margin (`type_margin` for v_i, `totals_margin` for diversity and
    coverage) costs nothing, and a larger one only its excess: the fit may use the slack of
    the issue's tolerances (0.03, 0.03 and 0.05) instead of trading one type against another.
    A per-type error beyond `type_limit` costs 100 times its excess squared on top, a wall
    that keeps every type inside the tolerance while the totals use the slack. The totals
    count `totals_weight` times the per-type sum. `first_weight` > 0 adds that many times
    the same loss of the first scenario alone (the paper-20 placement; with the demo's seed,
    the demo's own garden), so that one garden is held to the table as well as the mean.
    """

    totals_weight: float = 0.5
    type_margin: float = 0.0
    totals_margin: float = 0.0
    type_limit: float | None = None
    first_weight: float = 0.0


def loss_1l(summary: CycleSummary, weights: LossWeights | None = None) -> float:
    """Squared error against Table II 1L: per-type v_i, plus the weighted totals."""
    w = weights or LossWeights()

    def excess(error: float, margin: float) -> float:
        return max(0.0, abs(error) - margin) ** 2

    errors = [summary.normalised[n] - v for n, v in TABLE_II_1L.items()]
    per_type = sum(excess(e, w.type_margin) for e in errors)
    if w.type_limit is not None:
        per_type += 100.0 * sum(excess(e, w.type_limit) for e in errors)
    totals = (excess(summary.coverage - TABLE_II_1L_TOTALS["coverage"], w.totals_margin)
              + excess(summary.diversity - TABLE_II_1L_TOTALS["diversity"], w.totals_margin))
    return per_type + w.totals_weight * totals


def _objective(args: tuple[ParameterSet, list[FreeParameter], list[float],
                           list[tuple[Placement, int]], LossWeights, Measure | None]) -> float:
    base, space, values, scenarios, weights, measure = args
    results, finals = run_scenarios(apply(base, space, values), scenarios, measure=measure)
    placements = [pl for pl, _ in scenarios]
    loss = loss_1l(summarise(results, placements, finals), weights)
    if weights.first_weight > 0:
        first = summarise(results[:1], placements[:1], finals[:1])
        loss += weights.first_weight * loss_1l(first, weights)
    return loss


@dataclass
class FitResult:
    values: list[float]
    loss: float
    evaluations: int
    history: list[float]


def sep_cma_es(
    fun: Callable[[list[np.ndarray]], list[float]],
    x0: np.ndarray,
    sigma0: float,
    generations: int,
    rng: np.random.Generator,
    popsize: int | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> tuple[np.ndarray, float, int, list[float]]:
    """Separable CMA-ES (diagonal covariance) minimising `fun` over the unit box.

    `fun` takes a batch of candidate vectors and returns their losses. Candidates are
    clipped to [0, 1]. Returns the best vector, its loss, the evaluation count and the best
    loss per generation.
    """
    n = x0.size
    lam = popsize or 4 + int(3 * math.log(n))
    mu = lam // 2
    weights = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    weights /= weights.sum()
    mu_eff = 1.0 / (weights**2).sum()
    c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
    d_sigma = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma
    c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
    # the separable variant learns faster: (n + 2) / 3 times the full-covariance rates
    c_1 = (n + 2) / 3 * 2 / ((n + 1.3) ** 2 + mu_eff)
    c_mu = min(1 - c_1, (n + 2) / 3 * 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff))
    chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    mean, sigma = x0.astype(float).copy(), sigma0
    diag = np.ones(n)
    p_sigma, p_c = np.zeros(n), np.zeros(n)
    best_x, best_f, evals, history = mean.copy(), math.inf, 0, []
    for gen in range(generations):
        z = rng.standard_normal((lam, n))
        y = z * np.sqrt(diag)
        xs = np.clip(mean + sigma * y, 0.0, 1.0)
        fs = np.asarray(fun(list(xs)), dtype=float)
        evals += lam
        order = np.argsort(fs)
        if fs[order[0]] < best_f:
            best_f, best_x = float(fs[order[0]]), xs[order[0]].copy()
        history.append(best_f)
        # step in the clipped space so the mean follows what was really evaluated
        y_sel = (xs[order[:mu]] - mean) / sigma
        y_w = weights @ y_sel
        mean = mean + sigma * y_w
        p_sigma = (1 - c_sigma) * p_sigma + math.sqrt(c_sigma * (2 - c_sigma) * mu_eff) * (
            y_w / np.sqrt(diag))
        h_sigma = float(np.linalg.norm(p_sigma) / math.sqrt(1 - (1 - c_sigma) ** (2 * (gen + 1)))
                        < (1.4 + 2 / (n + 1)) * chi_n)
        p_c = (1 - c_c) * p_c + h_sigma * math.sqrt(c_c * (2 - c_c) * mu_eff) * y_w
        diag = ((1 - c_1 - c_mu) * diag + c_1 * p_c**2
                + c_mu * (weights[:, None] * y_sel**2).sum(axis=0))
        sigma *= math.exp((c_sigma / d_sigma) * (np.linalg.norm(p_sigma) / chi_n - 1))
        sigma = min(sigma, 0.5)
        if progress:
            progress(gen + 1, best_f, sigma)
    return best_x, best_f, evals, history


def fit(
    base: ParameterSet,
    start: ParameterSet,
    scenarios: Sequence[tuple[Placement, int]],
    generations: int,
    seed: int = 0,
    workers: int = 1,
    popsize: int | None = None,
    sigma0: float = 0.15,
    progress: Callable[[int, float, float], None] | None = None,
    weights: LossWeights | None = None,
    measure: Measure | None = None,
) -> FitResult:
    """Minimise the 1L loss from `start`'s values, the final gardens measured by `measure`
    (default: the simulator's disks); `base` supplies everything not fitted."""
    space = free_parameters(base)
    x0 = np.clip([p.to_unit(v) for p, v in zip(space, current_values(start, space, base),
                                               strict=True)], 0.0, 1.0)
    scen = list(scenarios)

    # one pool for the whole fit: starting worker processes each generation costs seconds
    pool = ProcessPoolExecutor(workers) if workers > 1 else None

    def batch(xs: list[np.ndarray]) -> list[float]:
        jobs = [(base, space, [p.to_value(u) for p, u in zip(space, x, strict=True)], scen,
                 weights or LossWeights(), measure) for x in xs]
        return list(pool.map(_objective, jobs)) if pool else [_objective(j) for j in jobs]

    try:
        best_x, best_f, evals, history = sep_cma_es(batch, x0, sigma0, generations,
                                                    np.random.default_rng(seed), popsize,
                                                    progress)
    finally:
        if pool:
            pool.shutdown()
    return FitResult([p.to_value(u) for p, u in zip(space, best_x, strict=True)], best_f,
                     evals, history)


def comparison_table(no_prune: CycleSummary, pruned: Mapping[str, CycleSummary]) -> str:
    """Per type: paper 1L / simulated no-prune, paper 1R / each simulated pruned cycle (one
    column per entry of `pruned`, named by its key); then totals, the worst cycle's, prunes
    and chosen types."""
    names = list(pruned)
    widths = [max(10, len(n) + 2) for n in names]
    head = f"{'plant type':<15}{'paper 1L':>10}{'sim none':>10}{'paper 1R':>10}" + "".join(
        f"{n:>{w}}" for n, w in zip(names, widths, strict=True))
    lines = [head, "-" * len(head)]

    def row(label: str, l1: str, none: str, r1: str, values: list[str]) -> str:
        return f"{label:<15}{l1:>10}{none:>10}{r1:>10}" + "".join(
            f"{v:>{w}}" for v, w in zip(values, widths, strict=True))

    for n in plant_catalog().names:
        lines.append(row(n, f"{TABLE_II_1L[n]:.3f}", f"{no_prune.normalised[n]:.3f}",
                         f"{TABLE_II_1R[n]:.3f}",
                         [f"{s.normalised[n]:.3f}" for s in pruned.values()]))
    lines.append("-" * len(head))
    for key in ("diversity", "coverage"):
        lines.append(row(key.upper(), f"{TABLE_II_1L_TOTALS[key]:.3f}",
                         f"{getattr(no_prune, key):.3f}", f"{TABLE_II_1R_TOTALS[key]:.3f}",
                         [f"{getattr(s, key):.3f}" for s in pruned.values()]))
    for key in ("diversity", "coverage"):
        lines.append(row(f"worst {key}", "", f"{getattr(no_prune, 'worst_' + key):.3f}", "",
                         [f"{getattr(s, 'worst_' + key):.3f}" for s in pruned.values()]))
    for key in ("prunes", "sessions"):
        lines.append(row(key, "", "", f"{TABLE_II_1R_TOTALS[key]:d}",
                         [f"{getattr(s, key):.1f}" for s in pruned.values()]))
    for name, s in pruned.items():
        chosen = ", ".join(f"{t} {c:.1f}" for t, c in
                           sorted(s.chosen_types.items(), key=lambda kv: -kv[1]))
        lines.append(f"prunes per type ({name}, mean per cycle): {chosen or 'none'}")
    return "\n".join(lines)
