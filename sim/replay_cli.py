"""``tde replay FILE.mcap``: an episode recorded by ``tde sim --record``, read back; its
summary line (or JSON), and with ``--out`` its summary.json and the figures ``tde sim
--out`` draws (:mod:`common.figures`), from the recording alone (:mod:`actor.recording`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="read a recorded episode (.mcap) back, redraw its figures")
    p.add_argument("file", type=Path, metavar="FILE.mcap",
                   help="a recording written by tde sim --record")
    p.add_argument("--out", type=Path, help="folder for summary.json and figures")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run_replay)


def run_replay(args: argparse.Namespace) -> int:
    from actor.recording import RecordingError, read_recording

    rec = read_recording(args.file)
    try:  # the file's data are untrusted: an inconsistent one is a typed error too
        if args.out:
            _write_outputs(args.out, rec)
        text = json.dumps(rec.summary) if args.json else _lines(rec.summary)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise RecordingError(f"{args.file}: an inconsistent tde recording "
                             f"({type(e).__name__}: {e})") from None
    print(text)
    return 0


def _write_outputs(out: Path, rec) -> None:
    """summary.json and the figures, as ``tde sim --out`` writes them."""
    from common import figures
    from common.cli.argtypes import make_out_dir

    make_out_dir(out)
    res = rec.result
    figures.write_episode_outputs(out, rec.grid, res, rec.summary, rec.snapshots)
    if res.misled_cells is not None:
        figures.diagnosis(rec.grid.values, res, out / "diagnosis.png", eps=rec.eps,
                          uninformed_path=rec.uninformed_path)


def _lines(summary: dict) -> str:
    """The summary line (tde actor's with its verdicts) and the diagnosis sentence."""
    from actor.cli import episode_line, summary_line

    runtime = "runtime" in summary and "verdicts" in summary  # tde actor's
    lines = [(summary_line if runtime else episode_line)(summary)]
    sentence = (summary.get("diagnosis") or {}).get("sentence")
    return "\n".join([*lines, sentence] if sentence else lines)
