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
    from actor.recording import read_recording

    rec = read_recording(args.file)
    if args.out:
        from common import figures
        from common.cli.argtypes import make_out_dir

        make_out_dir(args.out)
        res = rec.result
        figures.write_episode_outputs(args.out, rec.grid, res, rec.summary, rec.snapshots)
        if res.misled_cells is not None:
            figures.diagnosis(rec.grid.values, res, args.out / "diagnosis.png", eps=rec.eps,
                              uninformed_path=rec.uninformed_path)
    if args.json:
        print(json.dumps(rec.summary))
    else:
        from actor.cli import episode_line

        print(episode_line(rec.summary))
        sentence = rec.summary.get("diagnosis", {}).get("sentence")
        if sentence:
            print(sentence)
    return 0
