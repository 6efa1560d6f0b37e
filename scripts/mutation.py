"""Mutation testing of the modules that decide safety and results (`make mutation`; issue 34).

cosmic-ray mutates one module at a time and runs only that module's test files (scripts/mutation.toml)
after each mutant. It changes the module's file in place, so it runs on a copy of the working tree
(runs/mutation/tree, made afresh on every start: a run killed mid-mutant leaves no mutant behind, in
the copy or in the tree others work in). Each module's results are a cosmic-ray session
(runs/mutation/modules/NAME/session.sqlite) kept while the module, its tests and its settings are
unchanged, so an interrupted run resumes where it stopped. Long: hours for all modules on two cores;
made to run in the background (`nohup make mutation >/dev/null 2>&1 &`): progress goes to
runs/mutation/mutation.log, the report of survivors by module to runs/mutation/report.md (and .json),
rewritten after each module.

    python scripts/mutation.py [--only termination,metrics] [--fresh] [--out runs/mutation]
    python scripts/mutation.py --recheck [--only subgoals]

--recheck runs only the last report's survivors again, each against the current tests (minutes, not
hours): which of them new tests kill, written to runs/mutation/recheck.md. It changes no session and no
score in the report; `make mutation` after it gives the module's full figure.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import importlib.util
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "scripts" / "mutation.toml"
POLL_S = 30.0


def ensure_tool() -> None:
    """Install the `mutation` extra of pyproject.toml into this interpreter's environment when missing."""
    if importlib.util.find_spec("cosmic_ray") is not None:
        return
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["mutation"]
    print(f"installing {' '.join(extra)}", flush=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check", *extra], check=True)


class Log:
    def __init__(self, path: Path):
        self.path = path

    def __call__(self, message: str) -> None:
        line = f"{datetime.now().strftime('%Y-%m-%d %H:%M:%S')} {message}"
        print(line, flush=True)
        with self.path.open("a") as f:
            f.write(line + "\n")


def snapshot(tree: Path) -> str:
    """Copy the working tree (tracked files and untracked ones git does not ignore, as on disk) to `tree`;
    returns `git describe --always --dirty` of what was copied."""
    if tree.exists():
        shutil.rmtree(tree)
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            check=True, capture_output=True).stdout.decode().split("\0")
    for name in filter(None, listed):
        source = ROOT / name
        if source.is_file() and not source.is_symlink():
            target = tree / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    return subprocess.run(["git", "describe", "--always", "--dirty"], check=False, cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()


def function_ranges(source: str, names: list[str]) -> list[tuple[int, int]]:
    """(first, last) line of each qualified function name (Class.method or function) in `source`."""
    found: dict[str, tuple[int, int]] = {}

    def walk(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                    found[name] = (first, child.end_lineno)
                walk(child, name + ".")

    walk(ast.parse(source), "")
    missing = [n for n in names if n not in found]
    if missing:
        raise SystemExit(f"scripts/mutation.toml: no function {', '.join(missing)} in the module")
    return [found[n] for n in names]


def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """((line, col), (end line, end col)) of every annotation, when the module never evaluates them
    (`from __future__ import annotations`): a mutant there changes nothing the program does."""
    tree = ast.parse(source)
    lazy = any(isinstance(n, ast.ImportFrom) and n.module == "__future__"
               and any(a.name == "annotations" for a in n.names) for n in tree.body)
    if not lazy:
        return []
    spans = []
    for node in ast.walk(tree):
        found = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            found.append(node.returns)
            args = node.args
            found += [a.annotation for a in args.posonlyargs + args.args + args.kwonlyargs]
            found += [a.annotation for a in (args.vararg, args.kwarg) if a is not None]
        elif isinstance(node, ast.AnnAssign):
            found.append(node.annotation)
        spans += [((a.lineno, a.col_offset), (a.end_lineno, a.end_col_offset)) for a in found if a is not None]
    return spans


def skip_items(session: Path, keep, reason_of) -> int:
    """Mark pending work items for which keep(mutation) is false as skipped; returns how many."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    skipped = 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in list(db.pending_work_items):
            for mutation in item.mutations:
                if not keep(mutation):
                    db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED,
                                                          output=reason_of(mutation)))
                    skipped += 1
                    break
    return skipped


def counts(session: Path) -> tuple[int, int]:
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(session), WorkDB.Mode.open) as db:
        return db.num_work_items, db.num_results


def descendants(pid: int) -> list[int]:
    """Every live process under `pid` (from /proc): cosmic-ray starts each test run in a session of its
    own, so stopping cosmic-ray alone would leave that run going."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            parents[int(stat.parent.name)] = int(fields[1])
        except (OSError, IndexError, ValueError):
            continue
    found, frontier = [], [pid]
    while frontier:
        children = [p for p, parent in parents.items() if parent in frontier]
        found += children
        frontier = children
    return found


def stop(proc: subprocess.Popen) -> None:
    """End cosmic-ray and the test run it has going, and what that started (emulators, deri runs)."""
    below = descendants(proc.pid)
    proc.terminate()
    for pid in below:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def mutated_line(diff: str) -> str:
    added = [line[1:].strip() for line in (diff or "").splitlines()
             if line.startswith("+") and not line.startswith("+++")]
    return " / ".join(added)


def module_results(session: Path, source_lines: list[str], equivalent: list[dict]) -> dict:
    """Counts, score and survivors of one module's session."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    tally = {"mutants": 0, "killed": 0, "timeout": 0, "survived": 0, "equivalent": 0, "skipped": 0,
             "incompetent": 0, "not_run": 0, "pending": 0}
    survivors, equivalents = [], []
    with use_db(str(session), WorkDB.Mode.open) as db:
        results = dict(db.results)
        for item in db.work_items:
            tally["mutants"] += 1
            result = results.get(item.job_id)
            if result is None:
                tally["pending"] += 1
                continue
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                tally["skipped"] += 1
                continue
            if result.worker_outcome != WorkerOutcome.NORMAL or result.test_outcome is None:
                tally["not_run"] += 1  # no mutation possible here, or the worker failed
                continue
            if result.test_outcome == TestOutcome.INCOMPETENT:
                tally["incompetent"] += 1
                continue
            if result.test_outcome == TestOutcome.KILLED:
                tally["timeout" if (result.output or "").strip() == "timeout" else "killed"] += 1
                continue
            m = item.mutations[0]
            line_no = m.start_pos[0]
            entry = {"job": item.job_id, "line_no": line_no, "operator": m.operator_name,
                     "occurrence": m.occurrence, "line": source_lines[line_no - 1].strip(),
                     "mutated": mutated_line(result.diff), "diff": result.diff}
            reason = next((e["reason"] for e in equivalent if e.get("operator") == entry["operator"]
                           and e.get("line", "").strip() == entry["line"]
                           and e.get("mutated", "").strip() == entry["mutated"]), None)
            if reason is not None:
                tally["equivalent"] += 1
                equivalents.append({**entry, "reason": reason})
            else:
                tally["survived"] += 1
                survivors.append(entry)
    decided = tally["killed"] + tally["timeout"] + tally["survived"]
    tally["score"] = (tally["killed"] + tally["timeout"]) / decided if decided else None
    return {"tally": tally, "survivors": survivors, "equivalents": equivalents}


def run_module(spec: dict, settings: dict, tree: Path, state_dir: Path, fresh: bool, log: Log) -> dict:
    """Init (or resume) one module's session on the copy, run what is pending, and return its results."""
    name, path = spec["name"], spec["path"]
    state_dir.mkdir(parents=True, exist_ok=True)
    tests = [t for t in spec["tests"] if (tree / t.split("::")[0]).exists()]
    missing = [t for t in spec["tests"] if t not in tests]
    notes = [f"test file {t} is not in the tree: left out" for t in missing]
    source = (tree / path).read_text()
    from importlib.metadata import version

    fingerprint = hashlib.sha256(json.dumps({
        "source": source, "tests": {t: (tree / t.split("::")[0]).read_text() for t in tests},
        "spec": {k: v for k, v in spec.items() if k != "equivalent"},  # equivalents change only the report
        "settings": settings, "cosmic_ray": version("cosmic-ray")}, sort_keys=True).encode()).hexdigest()
    session, state_file = state_dir / "session.sqlite", state_dir / "state.json"
    state = json.loads(state_file.read_text()) if state_file.exists() else {}
    if fresh or state.get("fingerprint") != fingerprint or not session.exists():
        if state:
            log(f"{name}: module, tests or settings changed since the last run: starting over")
        session.unlink(missing_ok=True)
        state = {"fingerprint": fingerprint, "elapsed_s": 0.0}

    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    env.setdefault("MUJOCO_GL", "egl")
    imported = subprocess.run([sys.executable, "-c", "import app; print(app.__file__)"], check=False, cwd=tree,
                              env=env, capture_output=True, text=True).stdout.strip()
    if not imported.startswith(str(tree)):
        raise SystemExit(f"the copy's tests would import app from {imported!r}, not from {tree}")
    command = [sys.executable, "-m", "pytest", *settings["pytest_args"], *tests]
    if "baseline_s" not in state:
        log(f"{name}: clean run of {' '.join(tests)}")
        t0 = time.monotonic()
        clean = subprocess.run(command, check=False, cwd=tree, env=env, capture_output=True, text=True)
        state["baseline_s"] = time.monotonic() - t0
        if clean.returncode != 0:
            tail = (clean.stdout + clean.stderr).strip().splitlines()[-3:]
            log(f"{name}: the tests fail without any mutant; module left out: {' | '.join(tail)}")
            return {"name": name, "path": path, "tests": tests, "notes": notes + ["the clean run failed: " +
                    " | ".join(tail)], "tally": None, "survivors": [], "equivalents": [], "elapsed_s": 0.0}
    timeout = max(settings["timeout_min_s"], settings["timeout_factor"] * state["baseline_s"])
    config = state_dir / "config.toml"
    config.write_text(
        "[cosmic-ray]\n"
        f"module-path = {json.dumps(path)}\n"
        f"timeout = {timeout:.1f}\n"
        "excluded-modules = []\n"
        f"test-command = {json.dumps(shlex.join(command))}\n\n"
        "[cosmic-ray.distributor]\n"
        'name = "local"\n')
    if not session.exists():
        subprocess.run([sys.executable, "-m", "cosmic_ray.cli", "init", str(config), str(session)], cwd=tree,
                       env=env, check=True, capture_output=True)
        pattern = re.compile("|".join(f"(?:{e})" for e in settings.get("exclude_operators", [])) or "(?!)")
        n = skip_items(session, lambda m: not pattern.fullmatch(m.operator_name),
                       lambda m: "operator excluded in scripts/mutation.toml")
        spans = annotation_spans(source)
        n += skip_items(session, lambda m: not any(a <= tuple(m.start_pos) < b for a, b in spans),
                        lambda m: "in a type annotation, never evaluated (from __future__ import annotations)")
        ranges = function_ranges(source, spec["functions"]) if spec.get("functions") else None
        if ranges:
            n += skip_items(session, lambda m: any(a <= m.start_pos[0] <= b for a, b in ranges),
                            lambda m: "outside the functions selected in scripts/mutation.toml")
        total, done = counts(session)
        log(f"{name}: {total} mutants, {n} skipped (operators, annotations or functions left out), "
            f"clean run {state['baseline_s']:.1f} s, timeout {timeout:.0f} s")
    state_file.write_text(json.dumps(state))
    total, done = counts(session)
    if done < total:
        log(f"{name}: running {total - done} mutants")
        t0 = time.monotonic()
        with (state_dir / "exec.log").open("a") as out:
            proc = subprocess.Popen([sys.executable, "-m", "cosmic_ray.cli", "exec", str(config), str(session)],
                                    cwd=tree, env=env, stdout=out, stderr=subprocess.STDOUT)
            try:
                last = time.monotonic()
                while proc.poll() is None:
                    time.sleep(1.0)
                    if time.monotonic() - last >= POLL_S:
                        last = time.monotonic()
                        total, done = counts(session)
                        log(f"{name}: {done}/{total} done")
            finally:
                if proc.poll() is None:  # interrupted (Ctrl-C, kill): the pending mutants wait for the next start
                    stop(proc)
                    log(f"{name}: interrupted; `make mutation` resumes it")
                state["elapsed_s"] += time.monotonic() - t0
                state_file.write_text(json.dumps(state))
        if proc.returncode != 0:
            notes.append(f"cosmic-ray exec exited with {proc.returncode} (see {state_dir / 'exec.log'})")
    results = module_results(session, source.splitlines(), spec.get("equivalent", []))
    t = results["tally"]
    score = "n/a" if t["score"] is None else f"{100 * t['score']:.1f} %"
    log(f"{name}: score {score}: {t['killed']} killed, {t['timeout']} timed out, {t['survived']} survived, "
        f"{t['equivalent']} equivalent, {t['skipped']} skipped ({state['elapsed_s'] / 60:.1f} min of mutants)")
    return {"name": name, "path": path, "tests": tests, "notes": notes, "elapsed_s": state["elapsed_s"],
            "baseline_s": state["baseline_s"], "timeout_s": timeout, **results}


def write_report(out: Path, described: str, modules: list[dict]) -> None:
    decided = [m for m in modules if m["tally"]]
    killed = sum(m["tally"]["killed"] + m["tally"]["timeout"] for m in decided)
    survived = sum(m["tally"]["survived"] for m in decided)
    total = {"killed": killed, "survived": survived,
             "equivalent": sum(m["tally"]["equivalent"] for m in decided),
             "score": killed / (killed + survived) if killed + survived else None,
             "elapsed_s": sum(m["elapsed_s"] for m in modules)}
    report = {"tree": described, "written": datetime.now(UTC).isoformat(timespec="seconds"),
              "total": total, "modules": modules}
    (out / "report.json").write_text(json.dumps(report, indent=2))
    def pct(score):
        return "n/a" if score is None else f"{100 * score:.1f} %"

    lines = ["# Mutation testing: survivors by module", "",
             (f"Tree: {described}; written {report['written']}. Score: killed (timeouts included) over killed "
              "and surviving mutants, the equivalent ones left out."), "",
             "| module | file | mutants | skipped | killed | timed out | survived | equivalent | score | time |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for m in modules:
        t = m["tally"]
        if t is None:
            lines.append(f"| {m['name']} | {m['path']} | | | | | | | not run | |")
            continue
        lines.append(f"| {m['name']} | {m['path']} | {t['mutants']} | {t['skipped']} | {t['killed']} | "
                     f"{t['timeout']} | {t['survived']} | {t['equivalent']} | {pct(t['score'])} | "
                     f"{m['elapsed_s'] / 60:.1f} min |")
    lines += ["", (f"All listed modules: {pct(total['score'])} ({killed} killed, {survived} survived, "
                   f"{total['equivalent']} equivalent), {total['elapsed_s'] / 60:.1f} min of mutants."), ""]
    for m in modules:
        lines.append(f"## {m['name']} ({m['path']})")
        lines.append("")
        lines.append(f"Tests: {' '.join(m['tests'])}")
        for note in m["notes"]:
            lines.append(f"- note: {note}")
        if m["tally"] and m["tally"]["pending"]:
            lines.append(f"- {m['tally']['pending']} mutants not run yet (interrupted: `make mutation` resumes)")
        if m["tally"] and (m["tally"]["incompetent"] or m["tally"]["not_run"]):
            lines.append(f"- {m['tally']['incompetent']} incompetent, {m['tally']['not_run']} not applied or failed")
        lines.append("")
        for s in m["survivors"]:
            lines.append(f"- survived, line {s['line_no']}, {s['operator']} (occurrence {s['occurrence']}):")
            lines.append(f"  `{s['line']}` -> `{s['mutated']}`")
        for s in m["equivalents"]:
            lines.append(f"- equivalent, line {s['line_no']}, {s['operator']}: `{s['mutated']}`: {s['reason']}")
        if not m["survivors"] and not m["equivalents"] and m["tally"]:
            lines.append("- no survivor")
        lines.append("")
    (out / "report.md").write_text("\n".join(lines))


def apply_diff(source: str, diff: str) -> str:
    """`source` with a mutant's unified diff (one file, as cosmic-ray records it) applied."""
    hunks, current = [], None
    for line in (diff or "").splitlines():
        if line.startswith("@@"):
            current = (int(line.split()[1].split(",")[0][1:]), [], [])  # first line, old lines, new lines
            hunks.append(current)
        elif current is not None and line[:1] in (" ", "-", "+") and not line.startswith(("---", "+++")):
            if line[:1] in (" ", "-"):
                current[1].append(line[1:])
            if line[:1] in (" ", "+"):
                current[2].append(line[1:])
    lines = source.split("\n")
    for first, old, new in reversed(hunks):
        if lines[first - 1:first - 1 + len(old)] != old:
            raise ValueError("the mutant's diff does not match the module as it is now")
        lines[first - 1:first - 1 + len(old)] = new
    return "\n".join(lines)


def recheck(specs: list[dict], settings: dict, out: Path, log: Log) -> int:
    """Each chosen module's survivors in the last report, run again against the current tests."""
    report = out / "report.json"
    if not report.exists():
        raise SystemExit(f"no {report}: run `make mutation` first")
    last = {m["name"]: m for m in json.loads(report.read_text())["modules"]}
    tree = out / "recheck-tree"
    described = snapshot(tree)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    env.setdefault("MUJOCO_GL", "egl")
    lines = ["# Mutation testing: the last survivors against the current tests", "",
             (f"Tree: {described}; written {datetime.now(UTC).isoformat(timespec='seconds')}. Each survivor of "
              "the last full run (runs/mutation/report.md) applied alone and run against the module's tests "
              "as they are now. Not a score: `make mutation` gives that."), ""]
    for spec in specs:
        module = last.get(spec["name"])
        if not module or not module.get("survivors"):
            continue
        path = tree / spec["path"]
        original = path.read_text()
        tests = [t for t in spec["tests"] if (tree / t.split("::")[0]).exists()]
        command = [sys.executable, "-m", "pytest", *settings["pytest_args"], *tests]
        equivalent = spec.get("equivalent", [])
        state = out / "modules" / spec["name"] / "state.json"
        baseline = json.loads(state.read_text()).get("baseline_s", 0.0) if state.exists() else 0.0
        timeout = max(settings["timeout_min_s"], settings["timeout_factor"] * baseline)
        killed, alive, listed, stale = [], [], [], []
        try:
            for s in module["survivors"]:
                if any(e.get("operator") == s["operator"] and e.get("line", "").strip() == s["line"]
                       and e.get("mutated", "").strip() == s["mutated"] for e in equivalent):
                    listed.append(s)
                    continue
                try:
                    path.write_text(apply_diff(original, s["diff"]))
                except ValueError:
                    stale.append(s)
                    continue
                try:
                    run = subprocess.run(command, check=False, cwd=tree, env=env, capture_output=True, text=True,
                                         timeout=timeout)
                    (alive if run.returncode == 0 else killed).append(s)
                except subprocess.TimeoutExpired:
                    killed.append(s)
        finally:
            path.write_text(original)
        log(f"{spec['name']}: {len(module['survivors'])} survivors of the last run: {len(killed)} killed now, "
            f"{len(listed)} listed equivalent, {len(alive)} still alive, {len(stale)} no longer apply")
        lines += [f"## {spec['name']} ({spec['path']})", "",
                  (f"{len(module['survivors'])} survivors of the last run: {len(killed)} killed by the current "
                   f"tests, {len(listed)} listed equivalent, {len(alive)} still alive, {len(stale)} no longer "
                   "apply (the module changed)."), ""]
        for s in alive:
            lines += [f"- alive, line {s['line_no']}, {s['operator']}:", f"  `{s['line']}` -> `{s['mutated']}`"]
        lines.append("")
    (out / "recheck.md").write_text("\n".join(lines))
    log(f"recheck written to {out / 'recheck.md'}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="comma-separated module names of scripts/mutation.toml")
    parser.add_argument("--fresh", action="store_true", help="discard earlier results of the chosen modules")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "mutation")
    parser.add_argument("--config", type=Path, default=CONFIG)
    parser.add_argument("--recheck", action="store_true",
                        help="run only the last report's survivors again, against the current tests")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill ends the running mutant too (finally)
    ensure_tool()
    config = tomllib.loads(args.config.read_text())
    specs = config["module"]
    if args.only:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in wanted if n not in {s["name"] for s in specs}]
        if unknown:
            raise SystemExit(f"no module {', '.join(unknown)} in {args.config}; known: "
                             f"{', '.join(s['name'] for s in specs)}")
        specs = [s for s in specs if s["name"] in wanted]
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    log = Log(out / "mutation.log")
    if args.recheck:
        return recheck(specs, config["settings"], out, log)
    tree = out / "tree"
    described = snapshot(tree)
    log(f"tree {described} copied to {tree}; modules: {', '.join(s['name'] for s in specs)}")
    previous = {}
    if (out / "report.json").exists():  # modules not chosen this time keep their last results in the report
        previous = {m["name"]: m for m in json.loads((out / "report.json").read_text())["modules"]}
    done: dict[str, dict] = {}
    t0 = time.monotonic()
    for spec in specs:
        done[spec["name"]] = run_module(spec, config["settings"], tree, out / "modules" / spec["name"], args.fresh, log)
        merged = [done.get(s["name"]) or previous.get(s["name"]) for s in config["module"]]
        write_report(out, described, [m for m in merged if m is not None])
    log(f"done in {(time.monotonic() - t0) / 60:.1f} min; report: {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
