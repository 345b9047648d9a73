"""Shared by the benchmark scripts: the machine line and one's own section of
``docs/benchmarks.md`` (replaced in place, other sections left untouched)."""

from __future__ import annotations

import datetime
import os
import platform
import re
from pathlib import Path

from mtfactors._io import atomic_write_text

BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def machine():
    """``"<nproc> cores, <CPU model>, Python x.y, <date UTC>"``."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cores} cores (nproc), {model}, Python {platform.python_version()}, {date}"


def machines(units, what="units"):
    """``"Machine: <machines without their dates>; <what> from <first date> to <last date>"`` of result units
    that each record :func:`machine`."""
    described = [u["machine"].rsplit(", ", 1) for u in units]
    dates = sorted(date for _, date in described)
    return f"Machine: {'; '.join(sorted({m for m, _ in described}))}; {what} from {dates[0]} to {dates[-1]}"


def write_section(name, body, path=BENCHMARKS_MD):
    """Replace (or append) the section between ``<!-- name:begin -->`` and
    ``<!-- name:end -->`` in ``docs/benchmarks.md``, atomically."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    block = f"{begin}\n{body.rstrip()}\n{end}\n"
    text = path.read_text() if path.exists() else "# Benchmarks\n\nMeasured by the scripts in `benchmarks/`.\n\n"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end) + r"\n?", re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block
    atomic_write_text(path, text)


def run_units(run_and_save, units, workers):
    """``run_and_save(*unit)`` for every unit (each writes its own result file), in this process for one
    worker, else in ``workers`` spawned processes; prints each returned line as the unit finishes."""
    print(f"{len(units)} units to run on {workers} worker(s)", flush=True)
    if workers == 1:
        for unit in units:
            print("done", run_and_save(*unit), flush=True)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_and_save, *unit) for unit in units]
        for future in as_completed(futures):
            print("done", future.result(), flush=True)
