"""The mismatch matrix: every controller of one realistic task on plants off its model.

``python -m eval.mismatch --out OUT --drive traditional --model agents/policies/Traditional-Realistic-v2.zip
--filter-config agents/policies/Traditional-Realistic-v2.json [--baselines FilterMPC] [--seeds 0 1 2]``
runs :func:`eval.runner.run_compare` on the realistic suite's random stock once per plant of
:data:`CASES` (the nominal plant, the gear stiffness and the material 15 % either way, and the
softer gear with the harder material), each on its own folder ``OUT/<case>/`` with a shared
Oracle cache, resumable (a rerun only runs what is missing).  Every mismatched case plans the
Oracle on the plant's truth too (``--oracle-plant true``), and the table rates each controller
against it (on the nominal plant: against the Oracle), on the passes that the true plant can cut
at S_min; the others are counted apart.  Its Markdown (``OUT/mismatch.md``, and ``--md``) names
this command on its first line.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Sequence

from millenv.io import atomic_write_text, command_line
from millenv.validation import check_choice

from .config import CaseConfig, RunConfig
from .models import EXTRA_BASELINES, TRUE_PLANT_SUFFIX
from .suites import DRIVES, parse_mismatch

__all__ = ["CASES", "REFERENCES", "case_dir", "run_mismatch", "mismatch_table", "main"]

#: the plants of the matrix: nominal, each parameter 15 % either way (a gear's stiffness is known to
#: about +-15 % from its datasheet, a material's specific force varies as much between batches), and
#: the softer gear with the harder material
CASES = ("nominal", "gear_stiffness_scale=0.85", "gear_stiffness_scale=1.15", "k_f_scale=0.85", "k_f_scale=1.15",
         "gear_stiffness_scale=0.85,k_f_scale=1.15")
#: the references every case runs (the mismatched ones also on the true plant)
REFERENCES = ("Oracle", "FixedFeed")


def _case_items(case: str) -> list[str]:
    return [] if case == "nominal" else case.split(",")


def case_dir(case: str) -> str:
    """The folder name of a case (``gear_stiffness_scale-0.85_k_f_scale-1.15``)."""
    return "_".join(i.replace("=", "-") for i in _case_items(case)) or "nominal"


def _check_cases(cases: Sequence[str]) -> tuple[str, ...]:
    if isinstance(cases, str) or not cases:
        raise ValueError(f"cases must be a non-empty list of 'nominal' or KEY=VALUE[,KEY=VALUE] plants, got {cases!r}")
    for c in cases:
        if not isinstance(c, str) or (c != "nominal" and not parse_mismatch(_case_items(c))):
            raise ValueError(f"cases: {c!r} is neither 'nominal' nor KEY=VALUE[,KEY=VALUE]")
    if len(set(cases)) != len(cases):
        raise ValueError(f"cases must be distinct, got {list(cases)}")
    return tuple(cases)


def run_mismatch(out: str | Path, drive: str, models: Sequence[str] = (), *, seeds: Sequence[int] = (0, 1, 2),
                 cases: Sequence[str] = CASES, baselines: Sequence[str] = (), safety_filter=None,
                 link_encoders: bool = False, length_mm: float = 200.0, workers: int = 1, address: str | None = None,
                 progress: bool = True, command: str | None = None) -> dict[str, list[dict]]:
    """Run the matrix (see the module's docstring): ``{case: compare rows}``.

    Raises
    ------
    ValueError
        For a bad drive, case, baseline or seed, a model that cannot be used, or filter settings a
        baseline needs and lacks, each before any pass runs (every case's configs are built first).
    """
    check_choice("drive", drive, DRIVES)
    cases = _check_cases(cases)
    extra = tuple(baselines)
    bad = [b for b in extra if b not in EXTRA_BASELINES]
    if bad:
        raise ValueError(f"baselines must be a subset of {list(EXTRA_BASELINES)} (the references "
                         f"{list(REFERENCES)} always run), got {bad}")
    configs = {}
    for c in cases:
        mm = _case_items(c)
        configs[c] = CaseConfig(drives=(drive,), suite="realistic", scenarios=("realistic_random",), seeds=tuple(seeds),
                                baselines=REFERENCES + extra, mismatch=mm, oracle_plant="true" if mm else "nominal",
                                link_encoders=link_encoders, length_mm=length_mm)
    from .runner import run_compare
    out = Path(out)
    res = {}
    for c, cfg in configs.items():
        run = RunConfig(workers=workers, address=address, resume=True, oracle_cache=out / ".oracle_cache",
                        plots=False, progress=progress, command=command)
        if progress:
            print(f"[eval.mismatch] {drive}, {c}", file=sys.stderr, flush=True)
        res[c] = run_compare(out / case_dir(c), models, cases=cfg, safety_filter=safety_filter, run=run)
    return res


def _reference(case: str) -> tuple[str, str]:
    """A case's reference row and the rows' ratio column to it (:func:`eval.workers._case_rows`)."""
    return ("Oracle", "mrr_ratio_oracle") if case == "nominal" else \
        ("Oracle" + TRUE_PLANT_SUFFIX, "mrr_ratio_oracle_true")


def mismatch_table(results: dict[str, list[dict]], command: str | None = None) -> str:
    """The Markdown of :func:`run_mismatch`'s rows: per controller and plant, the mean over the
    passes the true plant can cut of MRR / its Oracle (``Oracle@true``; on the nominal plant the
    Oracle), the violation share of the cycle (total violation time over total cycle time), and
    the worst pass (the lowest ratio, the largest violation share, with their seeds)."""
    L = [f"<!-- {command} -->" if command else "<!-- eval.mismatch -->", "",
         "# Controllers on plants off the model", "",
         "Realistic suite, random stock. Ratio: mean over passes of MRR / the MRR of the Oracle planned on "
         "the plant's truth (`Oracle@true`; on the nominal plant, the Oracle). Violation: total time with "
         "|δ_T| > δ_ADM over total cycle time. Only the passes the true plant can cut at S_min are rated; "
         "`uncuttable` counts the others. Worst: the pass with the lowest ratio, and the one with the "
         "largest violation share (seed: value).", "",
         "| controller | plant | passes | uncuttable | MRR / Oracle@true | violation % of cycle | worst ratio | worst violation % |",
         "|---|---|---|---|---|---|---|---|"]
    skip = set(REFERENCES) | {r + TRUE_PLANT_SUFFIX for r in REFERENCES}
    controllers = list(dict.fromkeys(r["policy"] for rows in results.values() for r in rows
                                     if r["policy"] not in skip))
    for p in controllers:
        for case, rows in results.items():
            ref, col = _reference(case)
            # a pass is rated where its reference has a ratio (to itself): an infeasible one has none
            cut = {(r["scenario"], int(r["seed"])) for r in rows
                   if r["policy"] == ref and math.isfinite(r.get(col, math.nan))}
            mine = [r for r in rows if r["policy"] == p]
            if not mine:
                continue
            kept = [r for r in mine if (r["scenario"], int(r["seed"])) in cut]
            n_out = len(mine) - len(kept)
            ok = [r for r in kept if "mrr_mm3_s" in r and not r.get("error")]
            failed = len(kept) - len(ok)
            if not ok:
                L.append(f"| {p} | {case} | 0 | {n_out} | – | – | – | – |")
                continue
            ratio = {int(r["seed"]): r[col] for r in ok}
            viol = {int(r["seed"]): 100.0 * r["violation_time_s"] / r["cycle_time_s"] for r in ok}
            T = sum(r["cycle_time_s"] for r in ok)
            V = sum(r["violation_time_s"] for r in ok)
            s_lo = min(ratio, key=ratio.get)
            s_hi = max(viol, key=viol.get)
            mean = sum(ratio.values()) / len(ratio)
            L.append(f"| {p} | {case} | {len(ok)}" + (f" ({failed} failed)" if failed else "")
                     + f" | {n_out} | {mean:.3f} | {100.0 * V / T if T > 0 else 0.0:.3f} | "
                       f"s{s_lo}: {ratio[s_lo]:.3f} | s{s_hi}: {viol[s_hi]:.3f} |")
    return "\n".join(L) + "\n"


def build_parser() -> argparse.ArgumentParser:
    from agents.safety_filter import FilterConfig
    p = argparse.ArgumentParser(prog="python -m eval.mismatch", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output folder (one compare folder per plant)")
    p.add_argument("--drive", required=True, choices=DRIVES)
    p.add_argument("--model", action="append", default=[], metavar="[NAME=]PATH[@DRIVE]",
                   help="a PPO/SAC model zip (repeatable), as eval.compare's")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="random-stock seeds")
    p.add_argument("--cases", nargs="+", default=list(CASES), metavar="PLANT",
                   help="'nominal' or KEY=VALUE[,KEY=VALUE] (default: the nominal plant and the five mismatches)")
    p.add_argument("--baselines", nargs="*", default=[], help=f"extra rows, a subset of {list(EXTRA_BASELINES)}")
    p.add_argument("--link-encoders", action="store_true",
                   help="every plant with the traditional drive's optional link encoders")
    FilterConfig.add_arguments(p)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--address", default=None)
    p.add_argument("--md", default=None, metavar="PATH", help="also write the table here")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    from agents.safety_filter import FilterConfig
    args = build_parser().parse_args(argv)
    if args.md and not Path(args.md).resolve().parent.is_dir():
        print(f"error: --md {args.md}: its folder does not exist", file=sys.stderr)
        return 2
    import torch
    torch.set_num_threads(1)
    command = command_line("eval.mismatch", argv)
    t0 = time.time()
    try:
        res = run_mismatch(args.out, args.drive, args.model, seeds=args.seeds, cases=args.cases,
                           baselines=args.baselines, safety_filter=FilterConfig.from_args(args),
                           link_encoders=args.link_encoders, workers=args.workers, address=args.address,
                           progress=not args.no_progress, command=command)
    except (ValueError, ConnectionError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    text = mismatch_table(res, command)
    atomic_write_text(Path(args.out) / "mismatch.md", text)
    if args.md:
        atomic_write_text(Path(args.md), text)
    print(text)
    n = sum(len(r) for r in res.values())
    print(f"{n} passes in {time.time() - t0:.0f} s -> {args.out}/mismatch.md" + (f", {args.md}" if args.md else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
