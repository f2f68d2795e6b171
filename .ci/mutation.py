"""Mutation testing of the metric, statistics, control-law and codec layers (docs/TESTING.md).

Reads .ci/mutation.toml: one ``[[module]]`` per source file with the functions to mutate (all
of them, or the listed ones: the metric functions of an experiment type, not its simulation
hooks) and the tests that check them. Each module runs mutmut in its own work directory
(``.mutation/<name>/``: links to this checkout and a pyproject.toml whose ``[tool.mutmut]``
names that one file and only its tests), so a mutant runs only the tests of its module (mutmut
then narrows it further to the tests that call the mutated function). Prints, per module, the
killed / total mutants and the score, every surviving mutant with its diff (equivalent mutants
listed in the toml with the reason, shown as such and counted apart), and writes
``.mutation/summary.json``.

    .ci/mutation                 # every module
    .ci/mutation stats gains     # modules whose name contains one of the words
    .ci/mutation --list          # the modules and their tests
"""
from __future__ import annotations

import argparse
import difflib
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutation"
MUTMUT = Path(sys.executable).parent / "mutmut"
#: what a mutant's tests need besides the package and tests/ (linked into each work directory)
LINKS = ("scitdog_cli", "tests", "configs", "experiments", "layouts", "docs", "examples", "README.md")
KILLED = {"killed", "timeout", "segfault", "caught by type check"}


def _pattern(module: str, fn: str) -> str:
    """mutmut's mangled name of a function (``f``) or method (``Class.f``), as an fnmatch pattern
    of its mutants."""
    if "." in fn:
        cls, meth = fn.split(".", 1)
        return f"{module}.x\u01c1{cls}\u01c1{meth}__mutmut_*"
    return f"{module}.x_{fn}__mutmut_*"


NJIT_LINE = re.compile(r"^[ \t]*@njit[ \t]*$", re.M)


def _copy_without_njit(w: Path, file: str) -> None:
    """A module with ``kernels = true``: a copy of the package whose ``file`` has its ``@njit``
    decorator lines removed. mutmut leaves decorated functions alone, so the paper's equation
    kernels would not be mutated at all; without the decorator they are plain functions, and the
    run sets ``SCITDOG_NO_NUMBA=1`` so that every other kernel is the plain Python function too
    (``njit`` returns it unchanged: the same arithmetic, model/kernel_cache.py)."""
    shutil.copytree(ROOT / "scitdog_cli", w / "scitdog_cli", ignore=shutil.ignore_patterns("__pycache__"))
    src = w / file
    text, n = NJIT_LINE.subn("", src.read_text())
    if n == 0:
        raise SystemExit(f"{file}: kernels = true in .ci/mutation.toml but no @njit line in it")
    src.write_text(text)


def _setup(mod: dict) -> Path:
    missing = [t for t in mod["tests"] if not (ROOT / t).exists()]
    if missing:
        raise SystemExit(f"{mod['name']}: no such test file {', '.join(missing)} (.ci/mutation.toml)")
    w = WORK / mod["name"]
    if w.exists():
        shutil.rmtree(w)
    w.mkdir(parents=True)
    for name in LINKS:
        if name == "scitdog_cli" and mod.get("kernels"):
            _copy_without_njit(w, mod["file"])
        elif (ROOT / name).exists():
            (w / name).symlink_to(ROOT / name)
    cfg = {
        "source_paths": ["scitdog_cli"],
        "only_mutate": [mod["file"]],
        "pytest_add_cli_args_test_selection": list(mod["tests"]),
        # -p no:cacheprovider: nothing written into the linked tests/; -x: the first failure kills
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-x", "-q"],
        "also_copy": ["configs", "experiments", "layouts", "docs", "examples", "README.md"],
    }
    lines = ["", "[tool.mutmut]"] + [f"{k} = {json.dumps(v)}" for k, v in cfg.items()]
    (w / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text() + "\n".join(lines) + "\n")
    return w


def _results(w: Path, mod: dict) -> dict[str, str]:
    from mutmut.stats import status_by_exit_code

    meta = json.loads((w / "mutants" / (mod["file"] + ".meta")).read_text())
    module = mod["file"][:-3].replace("/", ".")
    fns = mod.get("functions") or []
    keep = [p.split("*")[0] for p in (_pattern(module, f) for f in fns)]
    out = {}
    for key, code in meta["exit_code_by_key"].items():
        if keep and not any(key.startswith(k) for k in keep):
            continue
        out[key] = status_by_exit_code[code]
    return out


def _diff(w: Path, key: str) -> str:
    r = subprocess.run([str(MUTMUT), "show", key], cwd=w, capture_output=True, text=True)
    return "\n".join(ln for ln in r.stdout.splitlines()[1:])


def _diffs(w: Path, mod: dict, keys: list[str]) -> dict[str, str]:
    """Every key's diff against its original function, read from mutmut's mutated copy of the
    file at once (``mutmut show`` per key starts a process each: minutes for a few hundred);
    ``mutmut show`` for a key whose function is not found there."""
    import ast

    src = (w / "mutants" / mod["file"]).read_text()
    lines = src.splitlines()
    defs: dict[str, list[str]] = {}

    def walk(node):
        for n in ast.iter_child_nodes(node):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                defs[n.name] = lines[n.lineno - 1:n.end_lineno]
            elif isinstance(n, ast.ClassDef):
                walk(n)

    walk(ast.parse(src))
    module = mod["file"][:-3].replace("/", ".")
    out = {}
    for k in keys:
        name = k[len(module) + 1:]
        base = name.rsplit("__mutmut_", 1)[0]
        a, b = defs.get(base + "__mutmut_orig"), defs.get(name)
        if a is None or b is None:
            out[k] = _diff(w, k)
            continue
        b = [b[0].replace(name, base + "__mutmut_orig")] + b[1:]
        out[k] = "\n".join(difflib.unified_diff(a, b, mod["file"], mod["file"], lineterm="", n=2))
    return out


def _changed(diff: str) -> tuple[str, str]:
    """The removed and the added line of a one-line mutant's diff ('' if not one line)."""
    minus = [ln[1:] for ln in diff.splitlines() if ln.startswith("-") and not ln.startswith("---")]
    plus = [ln[1:] for ln in diff.splitlines() if ln.startswith("+") and not ln.startswith("+++")]
    return (minus[0], plus[0]) if len(minus) == 1 and len(plus) == 1 else ("", "")


def _tolerance_flip(a: str, b: str) -> bool:
    """A comparison made strict or non-strict (``>=`` <-> ``>``, ``<=`` <-> ``<``) right before an
    operand offset by 1e-12 (``t >= t0 - 1e-12``, ``t <= t1 + 1e-12``)."""
    sm = difflib.SequenceMatcher(None, a, b, autojunk=False)
    ops = [o for o in sm.get_opcodes() if o[0] != "equal"]
    if len(ops) != 1:
        return False
    tag, i1, i2, j1, j2 = ops[0]
    if not ((tag == "delete" and a[i1:i2] == "=" and a[i1 - 1:i1] in "<>")
            or (tag == "insert" and b[j1:j2] == "=" and b[j1 - 1:j1] in "<>")):
        return False
    tail = a[i2:]
    return bool(re.match(r"=? [^&|()]*?[-+] 1e-12", tail))


def equivalent_reason(diff: str, patterns: list[dict]) -> str | None:
    """The reason a surviving mutant is equivalent by one of the toml's ``[[equivalent_pattern]]``
    (a regular expression on the removed and on the added line, or a named check)."""
    a, b = _changed(diff)
    if not a:
        return None
    for p in patterns:
        if p.get("check") == "tolerance_flip":
            if _tolerance_flip(a, b):
                return p["reason"]
        elif re.search(p["minus"], a) and re.search(p["plus"], b):
            return p["reason"]
    return None


def run_module(mod: dict, equivalent: dict, patterns: list[dict], jobs: int, rerun: bool = True) -> dict:
    w = WORK / mod["name"]
    t0 = time.monotonic()
    if rerun:
        w = _setup(mod)
        module = mod["file"][:-3].replace("/", ".")
        names = [_pattern(module, f) for f in mod.get("functions") or []]
        env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
        if mod.get("kernels"):
            env["SCITDOG_NO_NUMBA"] = "1"
        with open(w / "mutmut.log", "w") as f:
            r = subprocess.run([str(MUTMUT), "run", "--max-children", str(jobs), *names], cwd=w, stdout=f,
                               stderr=subprocess.STDOUT, env=env)
        rc = r.returncode
    else:
        rc = 0
    old = w / "row.json"
    dt = time.monotonic() - t0 if rerun or not old.exists() else json.loads(old.read_text()).get("seconds", 0.0)
    if rc != 0 or not (w / "mutants" / (mod["file"] + ".meta")).exists():
        tail = (w / "mutmut.log").read_text()[-3000:] if (w / "mutmut.log").exists() else "(not run)"
        return {"name": mod["name"], "error": f"mutmut exited {rc}", "log_tail": tail, "seconds": dt}
    res = _results(w, mod)
    survived = sorted((k for k, s in res.items() if s not in KILLED), key=_natural)
    diffs = _diffs(w, mod, survived)
    why = {k: equivalent.get(k) or equivalent_reason(diffs[k], patterns) for k in survived}
    equiv = [k for k in survived if why[k]]
    live = [k for k in survived if not why[k]]
    total, killed = len(res), sum(s in KILLED for s in res.values())
    out = {"name": mod["name"], "file": mod["file"], "total": total, "killed": killed,
           "equivalent": len(equiv), "survived": len(live), "seconds": round(dt, 1),
           "score": killed / total if total else float("nan"),
           "score_without_equivalent": killed / (total - len(equiv)) if total > len(equiv) else float("nan"),
           "surviving": {k: res[k] for k in live}, "equivalent_survivors": {k: why[k] for k in equiv}}
    with open(w / "survivors.md", "w") as log:
        for k in live:
            log.write(f"\n## {k}: {res[k]}\n{diffs[k]}\n")
        for k in equiv:
            log.write(f"\n## {k}: equivalent: {why[k]}\n{diffs[k]}\n")
    (w / "row.json").write_text(json.dumps(out, indent=1))
    return out


def _natural(k: str):
    head, _, n = k.rpartition("__mutmut_")
    return (head, int(n) if n.isdigit() else 0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("only", nargs="*", help="run the modules whose name contains one of these")
    ap.add_argument("--list", action="store_true", help="list the modules and their tests")
    ap.add_argument("-j", "--jobs", type=int, default=os.cpu_count() or 2, help="mutants run in parallel")
    ap.add_argument("--report", action="store_true",
                    help="no run: report the last run of each module from its work directory")
    a = ap.parse_args()
    cfg = tomllib.loads((ROOT / ".ci" / "mutation.toml").read_text())
    mods = [m for m in cfg["module"] if not a.only or any(o in m["name"] for o in a.only)]
    equivalent = cfg.get("equivalent", {})
    patterns = cfg.get("equivalent_pattern", [])
    if a.list:
        for m in mods:
            fns = ", ".join(m.get("functions") or ["(every function)"])
            print(f"{m['name']:<28} {m['file']}: {fns}\n{'':<28} tests: {' '.join(m['tests'])}")
        return 0
    WORK.mkdir(exist_ok=True)
    rows = []
    t0 = time.monotonic()
    for m in mods:
        print(f"== {m['name']} ({m['file']}) ...", flush=True)
        row = run_module(m, equivalent, patterns, a.jobs, rerun=not a.report)
        rows.append(row)
        if "error" in row:
            print(f"   ERROR: {row['error']}\n{row['log_tail']}")
            continue
        print(f"   {row['killed']}/{row['total']} killed ({100 * row['score']:.1f} %), "
              f"{row['equivalent']} equivalent, {row['survived']} surviving, {row['seconds']:.0f} s", flush=True)
    with open(WORK / "survivors.md", "w") as log:
        for r in rows:
            if (WORK / r["name"] / "survivors.md").exists():
                log.write(f"\n# {r['name']}\n" + (WORK / r["name"] / "survivors.md").read_text())
    print("\nSurviving mutants (diffs in .mutation/survivors.md; `cd .mutation/NAME && mutmut show KEY`):")
    for r in rows:
        for k, s in r.get("surviving", {}).items():
            print(f"  {k}: {s}")
    print("\nEquivalent mutants (the reasons: .ci/mutation.toml):")
    for r in rows:
        for k, why in r.get("equivalent_survivors", {}).items():
            print(f"  {k}: {why.splitlines()[0][:90]}")
    stale = sorted(set(equivalent) - {k for r in rows for k in r.get("equivalent_survivors", [])})
    ran = {r.get("file", "")[:-3].replace("/", ".") for r in rows}
    stale = [k for k in stale if any(k.startswith(m + ".") for m in ran)]
    if stale:
        print("\nListed as equivalent but killed or gone (update .ci/mutation.toml):")
        for k in stale:
            print(f"  {k}")
    print(f"\n{'module':<28} {'killed/total':>13} {'score':>7} {'equiv.':>7} {'w/o equiv.':>10} {'time':>6}")
    tk = tt = te = 0
    for r in rows:
        if "error" in r:
            print(f"{r['name']:<28} ERROR")
            continue
        tk, tt, te = tk + r["killed"], tt + r["total"], te + r["equivalent"]
        print(f"{r['name']:<28} {r['killed']:>6}/{r['total']:<6} {100 * r['score']:>6.1f}% {r['equivalent']:>7} "
              f"{100 * r['score_without_equivalent']:>9.1f}% {r['seconds']:>5.0f}s")
    if tt:
        print(f"{'all':<28} {tk:>6}/{tt:<6} {100 * tk / tt:>6.1f}% {te:>7} {100 * tk / (tt - te):>9.1f}% "
              f"{time.monotonic() - t0:>5.0f}s")
    (WORK / "summary.json").write_text(json.dumps(rows, indent=1))
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
