"""``uavris recover RUN_DIR``: turn the torn episode files of a run into readable ones.

A simulator that is killed mid-episode leaves ``episodes/NNNNNN.mcap.part`` (everything
up to its last flush: at most a second or two steps are lost). This writes each one as
a finished ``NNNNNN.mcap`` marked partial (``episode_log.recover_part``), which the
gateway then lists with ``"partial": true`` and serves like any other episode. A
resumed run replays that episode and replaces the file with the whole one.

Run it on a run that is not running: a ``.part`` written to in the last
``--quiet-s`` seconds (default 10) is left alone unless ``--force``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .episode_log import PART_SUFFIX, EpisodeLogError, recover_part

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _parts(target: Path) -> list[Path]:
    if target.is_file():
        return [target]
    folder = target / "episodes" if (target / "episodes").is_dir() else target
    return sorted(folder.glob(f"*.mcap{PART_SUFFIX}"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="uavris recover", description="Recover the torn MCAP episode files (.part) of "
        "a run as finished files marked partial.")
    parser.add_argument("run_dir", metavar="RUN_DIR",
                        help="a run folder (data/runs/<run_id>), its episodes/ folder, or "
                        "one .part file")
    parser.add_argument("--force", action="store_true",
                        help="also recover .part files that were written to recently")
    parser.add_argument("--quiet-s", type=float, default=10.0,
                        help="seconds without a write before a .part counts as abandoned")
    parser.add_argument("--dry-run", action="store_true", help="only say what would be done")
    args = parser.parse_args(argv)
    target = Path(args.run_dir)
    if not target.exists():
        print(f"uavris recover: {target}: no such file or folder", file=sys.stderr)
        return EXIT_USAGE
    parts = _parts(target)
    if not parts:
        print(f"uavris recover: nothing to recover in {target} (no *.mcap{PART_SUFFIX})")
        return EXIT_OK
    code = EXIT_OK
    now = time.time()
    for part in parts:
        age_s = now - part.stat().st_mtime
        if age_s < args.quiet_s and not args.force:
            print(f"uavris recover: {part.name}: written {age_s:.0f} s ago, the run may still "
                  f"be writing it; skipped (--force to recover it anyway)", file=sys.stderr)
            code = EXIT_FAILED
            continue
        if args.dry_run:
            print(f"would recover {part}")
            continue
        try:
            r = recover_part(part)
        except (FileExistsError, EpisodeLogError, OSError) as exc:
            print(f"uavris recover: {part.name}: {exc}", file=sys.stderr)
            code = EXIT_FAILED
            continue
        counts = ", ".join(f"{t} {n}" for t, n in sorted(r.message_counts.items()))
        tear = f"; torn: {r.error}" if r.error else ""
        print(f"{part.name}: {r.messages} messages ({counts}) -> {r.final} (partial){tear}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
