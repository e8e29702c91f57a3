"""The evaluation suite: the paper's experiments, every method on the same fixed instances.

    mrta-eval [--quick] [--only 1,3] [--out DIR] [--report-only]

Each cell (a preset, a map, a fleet size) is a folder of instances written once by
`mrta scenario gen` with a recorded seed. Heuristics and the learned models run through the
Rust simulator (`mrta eval`); the reference solvers (OR-Tools, the CLIP-MRTA MILP) make plans
that the Rust simulator scores (`mrta replay`), so every number comes from the same rules and
every schedule is validated. Finished (cell, method) results are cached, and a solver's plans
are appended per instance, so a rerun resumes where the last one stopped. The full suite's cache
is results/ (committed: the instances are regenerated from their seed, everything else is kept, so
a fresh clone rewrites the report or resumes the suite without solving again). Then the tables, the
paired t-tests and the box plots are written (docs/RESULTS.md and docs/figures/, or under the
output folder with --quick or --out).

Modules: `catalogue` (experiments, cells, method labels), `runner` (instances, policies and
solvers, the cache), `computation` (experiment 7), `report` (tables, t-tests, RESULTS.md),
`plots` (box plots) and `cli` (`mrta-eval`, `python -m mrta_train.suite`).
"""
