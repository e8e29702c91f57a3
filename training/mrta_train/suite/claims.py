"""The paper's own claims set against what the suite measures: each claim with the cells it was
checked on, the numbers, and whether it reproduces here."""

from __future__ import annotations

import numpy as np

from .catalogue import EXPERIMENTS
from .stats import paired_p

# the basic-preset cells of the paper's own setting and its generalisation (experiments 1 to 3, 6)
BASIC = [c for e in EXPERIMENTS if e.key in ("1", "2", "3", "6") for c in e.cells if c.preset == "basic"]
PAPER_SETTING = [c for e in EXPERIMENTS if e.key in ("1", "2") for c in e.cells]


def _mean(r: dict) -> float:
    return float(np.mean(r["success_rate"]))


def _ahead(data: dict, a: str, b: str, cells) -> tuple[int, int, int, list[str]]:
    """Over `cells` where both ran: cells where `a` is ahead of `b` with p < 0.05, behind with
    p < 0.05, and all, with each cell's means."""
    ahead = behind = n = 0
    detail = []
    for c in cells:
        r = data.get(c.name, {})
        if a not in r or b not in r or "success_rate" not in r[a] or "success_rate" not in r[b]:
            continue
        n += 1
        x, y = r[a]["success_rate"], r[b]["success_rate"]
        p = paired_p(x, y)
        significant = p is not None and p < 0.05
        ahead += significant and np.mean(x) > np.mean(y)
        behind += significant and np.mean(x) < np.mean(y)
        detail.append(f"{c.name} {np.mean(x):.4f} vs {np.mean(y):.4f}")
    return ahead, behind, n, detail


def _verdict(ahead: int, behind: int, n: int) -> str:
    if ahead == n:
        return "reproduces"
    if behind > 0:
        return "does not reproduce"
    return "partly: not significant on every cell"


def paper_claims(data: dict[str, dict[str, dict]]) -> list[str]:
    """Markdown bullets, one per claim that the cached results can check."""
    out = []
    pairs = [
        ("e2an-basic", "cam-basic", "E2AN above CAM"),
        ("e2an-basic", "capam-basic", "E2AN above CapAM"),
        ("cam-basic", "capam-basic", "CAM above CapAM"),
        ("capam-basic", "bigmrta", "CapAM above BiG-MRTA"),
        ("e2an-basic", "bigmrta", "E2AN above BiG-MRTA"),
        ("bigmrta", "random", "BiG-MRTA above random (RD)"),
        # the same architecture and features trained to imitate the project's search (issue 40)
        ("e2an-scarce", "bigmrta", "E2AN above BiG-MRTA, trained by imitating the search (e2an-scarce)"),
        ("e2an-scarce", "cam-basic", "E2AN above CAM, trained by imitating the search (e2an-scarce)"),
        ("e2an-scarce", "capam-basic", "E2AN above CapAM, trained by imitating the search (e2an-scarce)"),
    ]
    for a, b, claim in pairs:
        ahead, behind, n, detail = _ahead(data, a, b, BASIC)
        if n == 0:
            continue
        out.append(
            f"- **{claim}**: {_verdict(ahead, behind, n)}. Ahead with p < 0.05 on {ahead} of {n} basic cells, "
            f"behind on {behind} (means: {'; '.join(detail[:4])}{'; ...' if len(detail) > 4 else ''})."
        )
    small = [c for e in EXPERIMENTS if e.key == "0" for c in e.cells]
    milp = [
        (c, m)
        for c in small
        for m in data.get(c.name, {})
        if m.startswith("milp") and "success_rate" in data[c.name][m]
    ]
    if milp:
        pairs = [(c, m) for c, m in milp if "bigmrta" in data[c.name]]
        gaps = [abs(_mean(data[c.name][m]) - _mean(data[c.name]["bigmrta"])) for c, m in pairs]
        rows = [
            f"{c.name} {m} {_mean(data[c.name][m]):.4f}, bigmrta {_mean(data[c.name]['bigmrta']):.4f}" for c, m in pairs
        ]
        verdict = "reproduces: within a point on each" if max(gaps, default=1) < 0.01 else "does not reproduce"
        out.append(
            "- **BiG-MRTA about equal to CLIP (the MILP)**, checked on the small cells, the only ones where the "
            f"MILP finishes: {verdict} ({'; '.join(rows)})."
        )
    edf = [(c.name, _mean(data[c.name]["edf"])) for c in PAPER_SETTING if "edf" in data.get(c.name, {})]
    if edf:
        low = min(x for _, x in edf)
        out.append(
            f"- **EDF, which the paper never ran**, finishes {low:.4f} to {max(x for _, x in edf):.4f} of the tasks "
            f"on time on the {len(edf)} cells of the paper's setting (7 robots / 100 tasks, experiments 1 and 2): "
            "that setting leaves little for any allocator to gain, and the policies separate only with fewer "
            "robots (experiment 6)."
        )
    pure = [
        (c.name, _mean(data[c.name]["e2an-basic-pure"]))
        for c in PAPER_SETTING
        if "e2an-basic-pure" in data.get(c.name, {})
    ]
    if pure:
        out.append(
            "- **E2AN trained by REINFORCE alone** (`e2an-basic-pure`, the paper's method on this project's "
            f"CPU budget, not its 100-epoch schedule) reaches {min(x for _, x in pure):.4f} to "
            f"{max(x for _, x in pure):.4f} on the same cells, below EDF; the bundled `e2an-basic` starts with "
            "10 epochs of imitating BiG-MRTA. Whether REINFORCE alone reaches the paper's figures needs its "
            "full GPU schedule, which has not run (issue 20)."
        )
    return out
