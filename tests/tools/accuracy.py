"""Accuracy referee: the shipped accuracy figures measured on one checkout, and two such records compared.

usage::

    python -m tests.tools.accuracy run --out FILE.json [--quick]
    python -m tests.tools.accuracy compare BASE.json NEW.json [--allow PATTERN ...]

``run`` measures, through :func:`quadmj.sweep` on 2 local Dask workers (the project's own campaign code):

* ``helix-a`` and ``helix-b`` position RMSE (``pos_rmse_m`` of ``metrics.json``, after the settle time) for
  seeds 0-4, full flights, realistic sensors, no fault; the helix-A flights are seeds 0-4 of the consistency
  campaign below (the same flights ``quadmj fly helix-a --seed k`` flies) and the RMSE's min / median / max over
  its 100 seeds;
* the consistency campaign of docs/results/reliability.md ("Estimator consistency"),
  ``quadmj sweep helix-a --seeds 0..99``: the share of time after the settle time that ANEES/dof and ANIS/dof
  lie in their 95 % chi-square bands (``anees_band_frac``, ``anis_band_frac`` of the sweep's ``summary.json``);
* the fault campaign of docs/results/reliability.md ("The fault campaign"),
  ``quadmj sweep helix-b --duration 10 --seeds 0..49 --fault campaign`` and its five compound faults, default
  28-state filter: per fault arm the survivors, peak error median / max, recovery (back within 5 cm) median /
  max and RMSE median, as the sweep's campaign table reports them.

``--quick`` flies a smaller version of each (helix A 20 s x 10 seeds, fault campaign 5 seeds, helix B 2 seeds) to
check the tool itself; a quick record compares only with a quick one.

The record (JSON) holds the checkout measured (``quadmj.__file__``, its commit and whether its tree was clean),
the date, the machine, the load before and after, the wall time of each campaign, the sweep directories (kept
beside ``FILE.json``, in ``FILE.sweeps/``) and a flat ``{key: value}`` of the figures.

``compare`` prints one line per key with both values, the change and the tolerance, and exits 1 when any key
is beyond its tolerance (or is missing from one record), 0 otherwise. Tolerances, as the speed work's rule
states them ("RMSE within 1 %, ANEES in band within 0.01, every cell of the fault campaign within 5 %"):

* ``*/pos_rmse*`` of the helices: 1 % of the baseline;
* ``consistency/*_band_frac``: 0.01 absolute (ANIS held to the same rule as ANEES);
* ``fault/*``: 5 % of the baseline, with a floor for cells whose baseline is zero or tiny, where a relative
  rule means nothing: survivors 5 % of the runs (2 of 50), lengths 0.01 mm, times 0.01 s (the recovery of an arm
  that never leaves the 5 cm tube is exactly 0).

``--allow PATTERN`` (fnmatch on the key, repeatable) reports the keys a deliberate change is expected to move
as ``changed`` without failing: they are reported separately, not hidden.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

FAULTS = (
    "campaign",
    "rotor:0@5x0.9&dropout@5.5+0.5",
    "gust@5+1:1,0,0&dropout@5.3+0.5",
    "rotor:0@5x0.8&accel-bias:0.7,0,0",
    "wind:2,0,0&gyro-bias:0.01,0,0",
    "rotor:0@5x0.8&accel-bias@5:0.7,0,0",
)
RMSE_SEEDS = 5  # seeds 0.. of each helix whose RMSE is recorded one by one
WORKERS = 2

FULL = {"cons_seeds": 100, "cons_duration": None, "helix_b_seeds": RMSE_SEEDS, "fault_seeds": 50}
QUICK = {"cons_seeds": 10, "cons_duration": 20.0, "helix_b_seeds": 2, "fault_seeds": 5}

CELLS = ("survived", "peak_err_median_m", "peak_err_max_m", "recovery_median_s", "recovery_max_s",
         "pos_rmse_median_m")  # fmt: skip


def _git(root: Path, *args: str) -> str:
    try:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return ""


def _machine() -> str:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{platform.node()}: {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _sweep(name: str, sweeps: Path, what: str, seeds: range, **kw) -> tuple[object, dict, float]:
    """One campaign through :func:`quadmj.sweep`: its table, its ``summary.json`` and its wall time [s]."""
    import quadmj

    t0 = time.perf_counter()
    df = quadmj.sweep(what, seeds, workers=WORKERS, out=sweeps / name, **kw)
    wall = time.perf_counter() - t0
    summary = json.loads((Path(df.attrs["sweep_dir"]) / "summary.json").read_text())
    bad = df[df["status"] != "ok"]
    print(f"  {name}: {len(df)} flights in {wall:.0f} s, {len(bad)} not ok, load {_load()}", flush=True)
    return df, summary, wall


def _rmse(metrics: dict, df, prefix: str) -> None:
    """Seeds 0.. of a no-fault table one by one, and min / median / max over all its seeds."""
    import numpy as np

    ok = df[(df["status"] == "ok") & (df["fault"] == "none")].sort_values("seed")
    for seed in range(RMSE_SEEDS):
        row = ok[ok["seed"] == seed]
        metrics[f"{prefix}/seed{seed}/pos_rmse_m"] = float(row["pos_rmse_m"].iloc[0]) if len(row) else None
    v = ok["pos_rmse_m"].to_numpy(float)
    for stat, fn in (("min", np.min), ("median", np.median), ("max", np.max)):
        metrics[f"{prefix}/pos_rmse_{stat}_m"] = float(fn(v)) if len(v) else None
    metrics[f"{prefix}/ok"] = int(len(ok))


def measure(out: Path, quick: bool) -> dict:
    """Fly every campaign of the module docstring; the record written to ``out`` and returned."""
    import quadmj

    size = QUICK if quick else FULL
    root = Path(quadmj.__file__).resolve().parent.parent
    sweeps = out.with_suffix(".sweeps")
    sweeps.mkdir(parents=True, exist_ok=False)
    record = {
        "quick": quick,
        "quadmj": str(Path(quadmj.__file__).resolve()),
        "commit": _git(root, "rev-parse", "HEAD").strip(),
        "dirty": bool(_git(root, "status", "--porcelain", "--untracked-files=no", "quadmj").strip()),
        "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "machine": _machine(),
        "load_start": _load(),
        "workers": WORKERS,
        "sizes": size,
        "wall_s": {},
        "sweeps": str(sweeps),
    }
    metrics: dict = {}
    print(f"accuracy of {record['quadmj']} at {record['commit'][:10]} ({'quick' if quick else 'full'})", flush=True)

    df, summary, record["wall_s"]["consistency"] = _sweep(
        "consistency", sweeps, "helix-a", range(size["cons_seeds"]), duration=size["cons_duration"])
    cons = summary["consistency"]["none"]
    metrics["consistency/runs"] = cons["runs"]
    metrics["consistency/anees_band_frac"] = cons["anees_band_frac"]
    metrics["consistency/anis_band_frac"] = cons["anis_band_frac"]
    metrics["consistency/nees_mean_median"] = float(df["nees_mean"].median())
    metrics["consistency/est_pos_rmse_median_m"] = float(df["est_pos_rmse_m"].median())
    _rmse(metrics, df, "helix-a")

    df, _, record["wall_s"]["helix-b"] = _sweep("helix-b", sweeps, "helix-b", range(size["helix_b_seeds"]))
    _rmse(metrics, df, "helix-b")

    _, summary, record["wall_s"]["faults"] = _sweep(
        "faults", sweeps, "helix-b", range(size["fault_seeds"]), duration=10.0, fault=list(FAULTS))
    for row in summary["campaign"]:
        metrics[f"fault/{row['fault']}/runs"] = row["runs"]
        for cell in CELLS:
            metrics[f"fault/{row['fault']}/{cell}"] = row[cell]

    record["load_end"] = _load()
    record["metrics"] = metrics
    out.write_text(json.dumps(record, indent=1, allow_nan=True) + "\n")
    print(f"written {out}", flush=True)
    return record


def tolerance(key: str, base: float, runs: int | None = None) -> float | None:
    """The largest change of ``key`` from ``base`` that passes (None: the key is reported, not judged)."""
    leaf = key.rsplit("/", 1)[-1]
    if key.startswith("consistency/"):
        return 0.01 if leaf.endswith("_band_frac") else None
    if key.startswith(("helix-a/", "helix-b/")):
        if leaf == "ok":
            return 0.0
        return 0.01 * abs(base) if leaf.startswith("pos_rmse") else None
    if key.startswith("fault/"):
        if leaf == "runs":
            return 0.0
        if leaf == "survived":
            return 0.05 * (runs or base)
        floor = 0.01 if leaf.endswith("_s") else 1e-5
        return max(0.05 * abs(base), floor)
    return None


def _num(v) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _fmt(v: float | None, key: str) -> str:
    if v is None:
        return "-"
    if key.endswith("_m"):
        return f"{v * 1e3:.3f} mm"
    if key.endswith("_s"):
        return f"{v:.3f} s"
    if key.endswith("_frac"):
        return f"{v:.4f}"
    return f"{v:g}"


def compare(base: dict, new: dict, allow: list[str]) -> tuple[list[tuple[str, ...]], int]:
    """One row per key (key, base, new, change, tolerance, verdict) and the count of failures."""
    rows, failed = [], 0
    bm, nm = base["metrics"], new["metrics"]
    for key in list(bm) + [k for k in nm if k not in bm]:
        b, n = _num(bm.get(key)), _num(nm.get(key))
        runs = _num(bm.get(key.rsplit("/", 1)[0] + "/runs"))
        tol = tolerance(key, b if b is not None else 0.0, None if runs is None else int(runs))
        if key not in bm or key not in nm:
            verdict, d = "MISSING", None
        elif b is None or n is None:
            verdict, d = ("ok" if b is None and n is None else "DIFFERS"), None
        else:
            d = n - b
            verdict = "-" if tol is None else ("ok" if abs(d) <= tol + 1e-15 else "FAIL")
        if verdict in ("FAIL", "DIFFERS", "MISSING") and any(fnmatch.fnmatchcase(key, p) for p in allow):
            verdict = "changed"
        failed += verdict in ("FAIL", "DIFFERS", "MISSING")
        rel = "" if d is None or not b else f" ({100 * d / abs(b):+.2f} %)"
        rows.append((key, _fmt(b, key), _fmt(n, key), ("-" if d is None else _fmt(d, key)) + rel,
                     "-" if tol is None else _fmt(tol, key), verdict))  # fmt: skip
    return rows, failed


def _print_table(rows: list[tuple[str, ...]]) -> None:
    head = ("key", "base", "new", "change", "tolerance", "verdict")
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    print(" | ".join(h.ljust(w[i]) for i, h in enumerate(head)))
    print("-|-".join("-" * x for x in w))
    for r in rows:
        print(" | ".join(c.ljust(w[i]) for i, c in enumerate(r)))


def main(argv: list[str] | None = None) -> int:
    """The command line of the module docstring; the exit code."""
    ap = argparse.ArgumentParser(prog="python -m tests.tools.accuracy", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="measure this checkout")
    r.add_argument("--out", required=True, type=Path, help="the record (JSON); its sweeps go to OUT.sweeps/")
    r.add_argument("--quick", action="store_true", help="a small version of each campaign, to check the tool")
    c = sub.add_parser("compare", help="compare two records; exit 1 beyond a tolerance")
    c.add_argument("base", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--allow", action="append", default=[], metavar="PATTERN",
                   help="keys (fnmatch) a deliberate change moves: reported as 'changed', not failed")
    a = ap.parse_args(argv)
    if a.cmd == "run":
        if a.out.exists() or a.out.with_suffix(".sweeps").exists():
            print(f"error: {a.out} or its .sweeps folder exists", file=sys.stderr)
            return 2
        a.out.parent.mkdir(parents=True, exist_ok=True)
        measure(a.out, a.quick)
        return 0
    base, new = (json.loads(p.read_text()) for p in (a.base, a.new))
    if base.get("quick") != new.get("quick"):
        print("error: a quick record compares only with a quick one", file=sys.stderr)
        return 2
    for name, rec in (("base", base), ("new", new)):
        print(f"{name}: {rec['commit'][:10]}{' (dirty)' if rec.get('dirty') else ''} {rec['quadmj']} "
              f"{rec['date_utc']} UTC, load {rec['load_start']} -> {rec.get('load_end')}")  # fmt: skip
    rows, failed = compare(base, new, a.allow)
    _print_table(rows)
    changed = sum(r[-1] == "changed" for r in rows)
    print(f"{failed} beyond tolerance, {changed} changed as allowed, {len(rows)} keys")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
