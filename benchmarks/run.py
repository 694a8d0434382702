"""Run every benchmark and write the results table.

    python benchmarks/run.py [--out benchmarks/RESULTS.md] [-k EXPR]

Runs `pytest --benchmark-enable --benchmark-json=...` on each `benchmarks/bench_*.py` in a
process of its own (one after another), then writes a Markdown
table: one row per benchmark with its time, the peer it is compared with, the ratio
(peer time / seajax time, measured in the same run), compile time, device and dtype.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from _peers import near_idle

HERE = Path(__file__).resolve().parent


def table(data: dict, load_before=None, load_after=None) -> str:
    mi = data.get("machine_info", {})
    lines = [
        "# seajax benchmark results",
        "",
        f"Machine: {mi.get('cpu', {}).get('brand_raw', platform.processor())}, "
        f"{os.cpu_count()} cores, Python {mi.get('python_version', platform.python_version())}. "
        f"Date: {data.get('datetime', '')}.",
        "Ratio = peer time / seajax time, both measured in the same run; compile time is "
        "reported apart from run time. Each benchmark file runs in a fresh interpreter of its "
        "own; peers run in fresh interpreters without JAX, at their "
        "fastest BLAS threading; how each peer was measured (BLAS library, kernel, threads, "
        "environment overrides, load average) is listed under the table.",
        "",
        "| benchmark | seajax (median) | peer | ratio | compile s | device | dtype | notes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for b in data.get("benchmarks", []):
        ex = b.get("extra_info", {})
        med = b["stats"]["median"]
        ratio = ex.get("ratio")
        lines.append(
            "| {name} | {t} | {peer} | {ratio} | {comp} | {dev} | {dt} | {notes} |".format(
                name=b["name"],
                t=f"{med * 1e3:.3f} ms" if med < 1 else f"{med:.3f} s",
                peer=ex.get("peer", ""),
                ratio=f"{ratio:.1f}x" if isinstance(ratio, (int, float)) else "",
                comp=f"{ex['compile_s']:.2f}" if "compile_s" in ex else "",
                dev=ex.get("device", ""),
                dt=ex.get("dtype", ""),
                notes=str(ex.get("notes", "")).replace("|", "/"),
            )
        )
    conds = [(b["name"], b.get("extra_info", {}).get("peer_conditions"))
             for b in data.get("benchmarks", [])]
    conds = [(n, c) for n, c in conds if c]
    if conds:
        lines += ["", "Peer conditions:", ""]
        lines += [f"- `{n}`: {c}" for n, c in conds]
    if load_before is not None and load_after is not None:
        quiet = near_idle(load_before[0])
        lines += ["", f"Load average (1, 5, 15 min) at the start of the run: "
                  f"{', '.join(f'{v:.2f}' for v in load_before)}; at its end: "
                  f"{', '.join(f'{v:.2f}' for v in load_after)}"
                  + ("." if quiet else ": the machine was NOT near idle at the start, so "
                     "the ratios of this run are not results.")]
    return "\n".join(lines) + "\n"


def _run_files(k: str | None) -> tuple[dict | None, int]:
    """Each benchmark file in a pytest process of its own, one after another; the records
    merged in file order. A fresh interpreter per file keeps what one file leaves behind
    (compiled programs, memory, thread pools) out of the next file's timings: the PSO task
    ran 8 % slower after the LQR and plant benchmarks in the same process (DESIGN.md)."""
    merged, rc = None, 0
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(sorted(HERE.glob("bench_*.py"))):
            js = Path(tmp) / f"{i}.json"
            cmd = [sys.executable, "-m", "pytest", str(f), "--benchmark-enable",
                   "--benchmark-only", f"--benchmark-json={js}", "-q", "-p",
                   "no:cacheprovider", "-n", "0", "-o", "python_files=bench_*.py"]
            if k:
                cmd += ["-k", k]
            code = subprocess.call(cmd, cwd=HERE.parent)
            if code not in (0, 5):  # 5: no benchmark of this file selected by `-k`
                rc = rc or code
            if not js.exists() or not js.read_text().strip():
                continue
            data = json.loads(js.read_text())
            if merged is None:
                merged = data
            else:
                merged["benchmarks"] += data.get("benchmarks", [])
    return merged, rc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "RESULTS.md"))
    ap.add_argument("-k", default=None, help="pytest -k expression to select benchmarks")
    args = ap.parse_args(argv)
    load_before = os.getloadavg()
    data, rc = _run_files(args.k)
    load_after = os.getloadavg()
    if data is None:
        print("no benchmark results were written", file=sys.stderr)
        return rc or 1
    out = Path(args.out)
    tmp_out = out.with_suffix(".tmp")
    tmp_out.write_text(table(data, load_before, load_after))
    os.replace(tmp_out, out)
    print(f"wrote {out}")
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
