"""Run the input fuzz test and publish its counts: ``docs/results/fuzz_inputs.json`` and ``docs/reliability.md``.

    python -m benchmarks.fuzz_report

Runs ``tests/test_fuzz_inputs.py`` (exactly as CI does: the same bounded, derandomised examples) with
``FACEMOTION_FUZZ_REPORT`` set, writes the counts it recorded (cases tried, valid results, each
:class:`~facemotion_runtime.errors.FaceMotionError` subclass raised, crashes) with the versions and the
wall time to the JSON file, and rewrites the table between the ``fuzz:begin``/``fuzz:end`` markers of
``docs/reliability.md`` from it. A failing fuzz test (a crash) exits non-zero and publishes nothing.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULT = REPO / "docs" / "results" / "fuzz_inputs.json"
DOC = REPO / "docs" / "reliability.md"
BEGIN, END = "<!-- fuzz:begin (written by python -m benchmarks.fuzz_report) -->", "<!-- fuzz:end -->"
TARGETS = {"mesh": "mesh readers (`read_mesh`: OBJ, PLY)", "track": "transfer-track reader (`read_track`: .npz)",
           "models": "models-folder check (`ModelBundle(...).open()`)"}


def run_fuzz() -> tuple[dict, float]:
    with tempfile.TemporaryDirectory() as d:
        report = Path(d) / "fuzz.json"
        env = dict(os.environ, FACEMOTION_FUZZ_REPORT=str(report))
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(REPO / "runtime"), env.get("PYTHONPATH", "")])
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k",
                              "not reliability_doc",  # that test checks what this script publishes
                              str(REPO / "tests" / "test_fuzz_inputs.py")], cwd=REPO, env=env)
        wall = time.perf_counter() - t0
        if res.returncode != 0:
            raise SystemExit(f"the fuzz test failed (exit {res.returncode}); nothing published")
        return json.loads(report.read_text()), wall


def table(results: dict) -> str:
    rows = ["| target | cases tried | valid result | refused (one-line error) | crashes |",
            "|---|---:|---:|---|---:|"]
    for key, label in TARGETS.items():
        c = results[key]["counts"]
        refused = ", ".join(f"{c[k]} {k}" for k in sorted(c) if k.endswith("Error")) or "0"
        rows.append(f"| {label} | {c['tried']} | {c.get('valid', 0)} | {refused} | {c.get('crash', 0)} |")
    total = sum(results[k]["counts"]["tried"] for k in TARGETS)
    crashes = sum(results[k]["counts"].get("crash", 0) for k in TARGETS)
    return "\n".join(rows) + f"\n\n{total} cases in all, {crashes} crashes."


def main() -> None:
    from facemotion_runtime._atomic import atomic_path

    results, wall = run_fuzz()
    import hypothesis
    import numpy
    import onnxruntime
    import trimesh

    out = {"targets": results, "wall_seconds": round(wall, 1), "python": platform.python_version(),
           "versions": {"hypothesis": hypothesis.__version__, "numpy": numpy.__version__,
                        "onnxruntime": onnxruntime.__version__, "trimesh": trimesh.__version__},
           "command": "python -m benchmarks.fuzz_report", "date": time.strftime("%Y-%m-%d")}
    with atomic_path(RESULT) as tmp:
        tmp.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    text = DOC.read_text()
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    with atomic_path(DOC) as tmp:
        tmp.write_text(text[:start] + "\n" + table(results) + "\n" + text[end:])
    print(table(results))


if __name__ == "__main__":
    main()
