"""What the suite runs: the paper's experiments as cells (a preset, a map, a fleet size), and the
methods (heuristics, models, solvers with a time budget) named by their labels."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from ..paths import REPO
from ..presets import HEURISTICS, preset

SEED = 2026  # every cell's instances: `mrta scenario gen --seed 2026`


@dataclass(frozen=True)
class Cell:
    name: str
    preset: str  # basic | payload
    map: str  # a benchmark map's file stem
    robots: int
    tasks: int = 100
    # keep only instances whose scarcest specific robot type has exactly this many robots
    scarcest: int | None = None
    # OR-Tools budgets (seconds) run on this cell besides the suite's, and the anytime solve at
    # 10 s where it runs (not with --quick)
    long_budgets: tuple[float, ...] = ()
    # task constraints, as `mrta scenario gen` options (--allowed-share, --priorities)
    constraints: tuple[str, ...] = ()

    @property
    def metric(self) -> str:
        """What the cell's table ranks by: the weighted success rate where tasks have priorities."""
        return "weighted_success_rate" if "--priorities" in self.constraints else "success_rate"

    @property
    def reference(self) -> str:
        """The E2AN model the t-tests compare against."""
        return "e2an-payload" if self.preset == "payload" else "e2an-basic"


@dataclass(frozen=True)
class Experiment:
    key: str
    title: str
    about: str
    cells: list[Cell]
    # "milp" (the exact MILP) and "routing" (OR-Tools, PyVRP and VROOM on the shared formulation)
    solvers: list[str] = field(default_factory=list)
    search: bool = False  # the rollout policy and the anytime solve run here too
    plans: bool = False  # the plan policy runs here too


MAZE, COMPLEX = "maze-128-128-10", "maze-128-128-2"
EXPERIMENTS = [
    Experiment(
        "0",
        "Small instances, against the exact MILP",
        "The CLIP-MRTA MILP only finishes on small instances, so it is compared here.",
        [Cell("small3-maze", "basic", MAZE, 3, 15), Cell("small4-maze", "basic", MAZE, 4, 20)],
        ["milp", "routing"],
        plans=True,
    ),
    Experiment(
        "1",
        "In distribution: basic 7/100 on the benchmark maze",
        "The paper's training setting.",
        [Cell("basic-maze", "basic", MAZE, 7)],
        ["milp", "routing"],
        search=True,
        plans=True,
    ),
    Experiment(
        "2",
        "Generalisation to unseen maps: basic 7/100",
        "Learned methods and heuristics on the maps no model was trained on.",
        [
            Cell(f"basic-{m}", "basic", m, 7)
            for m in [COMPLEX, "maze-32-32-4", "room-64-64-16", "room-64-64-8", "Berlin_1_256", "random-64-64-20"]
        ],
        search=True,
        plans=True,
    ),
    Experiment(
        "3",
        "Scalability on the benchmark maze",
        "Fleets and task sets smaller and larger than the training setting.",
        [
            Cell("scale4-50", "basic", MAZE, 4, 50),
            Cell("scale10-150", "basic", MAZE, 10, 150),
            Cell("scale14-200", "basic", MAZE, 14, 200),
        ],
        ["routing"],
        plans=True,
    ),
    Experiment(
        "4",
        "Diverse payloads",
        "The payload preset: 15/100 on the wild map den520d, two other wild maps, and other sizes.",
        [
            Cell("payload15-den520d", "payload", "den520d", 15),
            Cell("payload15-den001d", "payload", "den001d", 15),
            Cell("payload15-lak202d", "payload", "lak202d", 15),
            Cell("payload8-50", "payload", "den520d", 8, 50),
            Cell("payload30-200", "payload", "den520d", 30, 200),
        ],
        ["routing"],
        plans=True,
    ),
    Experiment(
        "6",
        "Hard regimes, where policies differ",
        "Fewer robots than the paper's setting, and the payload preset with its scarcest robot type at 2 "
        "robots; the last three cells, harder still, run OR-Tools at 30 s too.",
        [
            Cell("hard5-maze", "basic", MAZE, 5),
            Cell("hard4-maze", "basic", MAZE, 4),
            Cell("hard5-complex", "basic", COMPLEX, 5),
            Cell("hard4-complex", "basic", COMPLEX, 4),
            Cell("payload15-scarce2", "payload", "den520d", 15, scarcest=2),
            Cell("hard3-complex", "basic", COMPLEX, 3, long_budgets=(30.0,)),
            Cell("hard3-room", "basic", "room-64-64-8", 3, long_budgets=(30.0,)),
            Cell("hard4-150", "basic", MAZE, 4, 150, long_budgets=(30.0,)),
        ],
        ["routing"],
        search=True,
        plans=True,
    ),
    Experiment(
        "8",
        "Task constraints and priorities",
        "Basic 7/100 on the benchmark maze with 30% of the tasks restricted to 1-3 of the robots (`robots` "
        "lists) and priorities 1, 2 or 5 drawn uniformly, ranked by the weighted success rate (the "
        "priorities done on time / all the priorities); OR-Tools' prize for a task is its priority. "
        "The models were trained without either (e2an-scarce with the lists in a quarter of its batches): "
        "the restrictions reach them through the mask and the edge set, the priorities not at all.",
        [
            Cell(
                "constrained-maze",
                "basic",
                MAZE,
                7,
                constraints=("--allowed-share", "0.3", "--allowed-max", "3", "--priorities", "1,2,5"),
            )
        ],
        ["routing"],
        search=True,
        plans=True,
    ),
]
# Experiment 7: per-decision latency and memory of every policy at these (robots, tasks).
SCALES = [(4, 50), (7, 100), (10, 150), (14, 200)]
# The cells of the benchmark maze at the computation scales, for the solvers' rows.
SCALE_CELLS = {(4, 50): "scale4-50", (7, 100): "basic-maze", (10, 150): "scale10-150", (14, 200): "scale14-200"}
# Stand-ins from maps/ when the benchmark maps are absent (--quick only: a smoke run).
STAND_INS = {
    MAZE: "maze-100-c10",
    COMPLEX: "maze-100-c10",
    "maze-32-32-4": "maze-100-c10",
    "room-64-64-16": "rooms-100-r8",
    "room-64-64-8": "rooms-100-r8",
    "Berlin_1_256": "warehouse-100-s10",
    "random-64-64-20": "warehouse-100-s10",
    "den520d": "rooms-100-r8",
    "den001d": "rooms-100-r8",
    "lak202d": "warehouse-100-s10",
}


ROLLOUT = "rollout"  # the rollout policy with its defaults
# the rollout policy with 6 candidates ranked by travel (`nearest`) rather than by the model:
# ahead of the defaults on every hard cell, and its p99 at 7/100 under 25 ms (docs/BENCHMARKS.md)
ROLLOUT_NEAREST = "rollout-nearest"
# the rollout guided by the search-distilled model (issue 40), with as many candidates
ROLLOUT_SCARCE = "rollout-scarce"
ROLLOUTS = {  # label: `--policy`
    ROLLOUT: "rollout",
    ROLLOUT_NEAREST: "rollout:guide=nearest,k=6",
    ROLLOUT_SCARCE: "rollout:guide=e2an-scarce,k=6",
}


def rollouts_for(preset_name: str) -> list[str]:
    """The rollouts a cell of the preset runs: the one guided by a basic model on basic cells only."""
    return [m for m in ROLLOUTS if preset_name == "basic" or m != ROLLOUT_SCARCE]


# the plan policy (issue 39): a schedule searched at the first decision (200 ms) and followed,
# with 10 ms (100 ms) more search before each later decision for plan-10 (plan-100): what a live
# session gets between events, as `mrta eval` reproduces it; plan-1s-10 with a first search of 1 s
PLANS = {  # label: `--policy`
    "plan": "plan",
    "plan-10": "plan:improve_ms=10",
    "plan-100": "plan:improve_ms=100",
    "plan-1s-10": "plan:budget_ms=1000,improve_ms=10",
}
SLOW_PLANS = ("plan-100", "plan-1s-10")  # 2 to 10 s and more per instance: left out by --skip-slow


# the reference solvers, whose plans `mrta replay` scores: the MILP, and the routing solvers a
# user would otherwise pick (`formulation`); all but VROOM run against the budget in their label
# ("pyvrp-10s"), VROOM at its default exploration level ("vroom")
TIMED_SOLVERS = ("milp", "ortools", "pyvrp")
VROOM = "vroom"


def budget_label(s: float, solver: str = "ortools") -> str:
    return f"{solver}-{s:g}s"


LONG_ANYTIME = 10.0  # the anytime solve's budget on the cells with long budgets (seconds)


# the anytime solve guided and seeded by another model than the cell's reference: label suffix
# ("anytime-1s-scarce") -> model; run at 1 s on the hard cells of the basic preset
ANYTIME_GUIDES = {"scarce": "e2an-scarce"}
HARD = "6"  # the experiment of the hard regimes


def anytime_label(s: float, guide: str = "") -> str:
    """The anytime solve (`mrta eval --budget-ms`) guided by the cell's reference model, or by
    the model of `ANYTIME_GUIDES[guide]`."""
    return f"anytime-{s:g}s" + (f"-{guide}" if guide else "")


def anytime_parts(method: str) -> tuple[float, str | None] | None:
    """(seconds, guiding model or None for the cell's reference) of an anytime label."""
    parts = method.split("-")
    if len(parts) not in (2, 3) or parts[0] != "anytime" or not parts[1].endswith("s"):
        return None
    guide = parts[2] if len(parts) == 3 else ""
    if guide and guide not in ANYTIME_GUIDES:
        return None
    try:
        return float(parts[1][:-1]), ANYTIME_GUIDES.get(guide)
    except ValueError:
        return None


def anytime_seconds(method: str) -> float | None:
    parts = anytime_parts(method)
    return None if parts is None else parts[0]


def method_seconds(method: str) -> float | None:
    """A solver's time budget from its label ("ortools-10s" -> 10.0), None for a policy."""
    name, _, budget = method.rpartition("-")
    if name in TIMED_SOLVERS and budget.endswith("s"):
        return float(budget[:-1])
    return None


def is_solver(method: str) -> bool:
    """A reference solver's label (its plans are scored by `mrta replay`), not a policy's."""
    return method == VROOM or method_seconds(method) is not None


def models_for(preset_name: str) -> list[str]:
    """Every model in models/ whose card has the preset's payload types."""
    want = preset(preset_name).payload_types
    names = []
    for card in sorted((REPO / "models").glob("*.json")):
        meta = json.loads(card.read_text())
        if meta.get("payload_types", 1) == want and (REPO / "models" / f"{card.stem}.onnx").exists():
            names.append(card.stem)
    return names


def policy_args(method: str, reference: str = "e2an-basic") -> list:
    """The `--policy` arguments of `mrta eval` and `mrta bench decision` for a heuristic, a model,
    the rollout policy or (`mrta eval` only) the anytime solve guided by `reference`."""
    if method in HEURISTICS:
        return ["--policy", method]
    if method in ROLLOUTS:
        return ["--policy", ROLLOUTS[method]]
    if method in PLANS:
        return ["--policy", PLANS[method]]
    anytime = anytime_parts(method)
    if anytime is not None:
        seconds, guide = anytime
        return ["--policy", guide or reference, "--budget-ms", f"{seconds * 1e3:g}"]
    return ["--policy", "e2an", "--model", REPO / "models" / f"{method}.onnx"]


def order(methods: list[str]) -> list[str]:
    """Heuristics first, then by name, a solver's budgets in increasing order (1 s before 10 s),
    and last the searches: the rollout policies, the plan policies, then the anytime solve by
    budget."""

    def key(m: str):
        if m in ROLLOUTS:
            return (1, 0, 0.0)
        if m in PLANS:
            return (1, 1, float(list(PLANS).index(m)))
        if anytime_seconds(m) is not None:
            return (1, 2, anytime_seconds(m), m)  # a budget's guided runs after its plain one
        seconds = method_seconds(m)
        return (0, m, 0.0) if seconds is None else (0, m.rpartition("-")[0], seconds)

    return [m for m in HEURISTICS if m in methods] + sorted((m for m in methods if m not in HEURISTICS), key=key)
