"""Is a batch folder complete? (``quadlog check DIR``; README "What quadlog promises").

index.json is written last by a batch (after index.csv and index.html), and removed first when
a batch starts: a batch folder without it did not finish. Every row whose run has results
(status ok or partial) must point at a complete run folder
(:func:`quadlog.replay.outputs.check_run_dir`; a what-if variant's folder by its own rule,
:func:`quadlog.whatif.outputs.check_whatif_dir`, hashes included).
"""

from __future__ import annotations

from pathlib import Path

from quadlog.batch.index import read_index
from quadlog.errors import QuadlogError


def check_batch_dir(d: Path, *, hashes: bool = True) -> tuple[str, list[str]]:
    """("complete" | "partial" | "incomplete", reasons) of a batch output folder."""
    from quadlog.replay.outputs import check_run_dir
    from quadlog.whatif.outputs import check_whatif_dir, is_whatif_dir

    if not (d / "index.json").is_file():
        return "incomplete", ["no index.json: the batch did not finish (it is written last)"]
    try:
        doc = read_index(d)
    except QuadlogError as err:
        return "incomplete", [str(err)]
    problems, partial = [], []
    for r in doc.get("rows", []):
        rid = "/".join(str(r.get(k)) for k in ("log_id", "variant", "state_source"))
        status = r.get("status")
        if status not in ("ok", "partial"):
            partial.append(f"{rid}: {status}: {r.get('reason')}")
            continue
        if not r.get("summary"):
            problems.append(f"{rid}: the index lists no summary")
            continue
        run = (d / str(r["summary"])).parent
        # a what-if variant's folder (whatif.json): the replay's rule called it incomplete
        # (no summary.json) and so never verified its files
        check = check_whatif_dir if is_whatif_dir(run) else check_run_dir
        st, why = check(run, hashes=hashes)
        if st == "incomplete":
            problems.extend(f"{rid}: {w}" for w in why)
        elif st == "partial" or status == "partial":
            partial.extend(f"{rid}: {w}" for w in (why or [str(r.get("reason"))]))
    if problems:
        return "incomplete", problems
    return ("partial", partial) if partial else ("complete", [])
