"""Faults injected and survived, entries tampered and refused, fuzzed entries refused or accepted.

Run: ``python benchmarks/bench_faults.py [--sections faults,tamper,fuzz] [--fuzz N] [--entries DIR] [--suite S]
[--quick] [--out DIR]``; ``--entries`` is the shipped board tampered and fuzzed (default
``leaderboard/entries``), ``--suite`` the suite the faults' evaluations run on (default the default suite).

- ``faults``: a real SIGKILL of ``train.py`` after a resume point (then ``--resume``), of
  ``evaluate.py --leaderboard`` and of a reference build (``references.generate``) mid-way (then the
  same command again), and a Ray worker that ``os._exit``\\ s once; for each, what was redone and whether
  the result is bitwise the same as a run never interrupted.
- ``tamper``: every rank-deciding field of the shipped PPO entry edited, a reference claimed, a
  policy file and a model file changed; each must be refused by loading or by ``--verify``.
- ``fuzz``: ``--fuzz`` seeded mutations of each of several shipped entries through ``load_entry``;
  refused (one line), accepted (valid) or crashed (must be 0).

``--quick`` (CI) trains and evaluates less and fuzzes 30 cases per entry. Results go to
``benchmarks/results/bench_faults.json`` and the tables in ``docs/results.md``; ``--out DIR`` writes
``DIR/bench_faults.json`` only.
"""

from __future__ import annotations

import argparse
import copy
import io
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from report import add_output_args, check_at_least, measured, parse_sections, provenance, publish  # noqa: E402
from tamper import FAULTY_POLICIES, RESUME_HP, TAMPERS, fuzz, kill_when  # noqa: E402

from baselines.leaderboard.entries import EntryError, evaluate_entry, load_entry, verify_entry  # noqa: E402
from baselines.leaderboard.jobs import read_records  # noqa: E402
from baselines.leaderboard.suite import DEFAULT_SUITE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("faults", "tamper", "fuzz")
FUZZED = ("ppo.json", "greedy.json", "oracle.json")  # a learned entry with artefacts, two reference entries
DRIFT = """import numpy as np
from baselines.policies.base import Policy


class Drift(Policy):
    name = "drift"

    def act(self, obs, t):
        return np.full((obs.shape[0], 2), 0.1, dtype=np.float32)
"""


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3600, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} … failed: {proc.stderr[-2000:]}")
    return proc


def _tensors(run: Path, name: str) -> dict:
    import torch

    with zipfile.ZipFile(run / name) as z:
        return {n: torch.load(io.BytesIO(z.read(n)), weights_only=False) for n in z.namelist() if n.endswith(".pth")}


def _same(x, y) -> bool:
    import torch

    if isinstance(x, torch.Tensor):
        return bool(torch.equal(x, y))
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y))
    return x == y


def fault_train(tmp: Path, quick: bool) -> dict:
    import numpy as np
    import torch

    total, ckpt, every = (1920, 320, 640) if quick else (7680, 1280, 2560)
    (tmp / "hp.yml").write_text(RESUME_HP)
    flags = [sys.executable, "train.py", "--scenario", "small", "--hyperparams", str(tmp / "hp.yml"),
             "--total-timesteps", str(total), "--eval-freq", str(every), "--eval-episodes", "2",
             "--checkpoint-freq", str(ckpt), "--references", "", "--no-progress-bar"]
    clean, killed = tmp / "train_clean", tmp / "train_killed"
    _run([*flags, "--out", str(clean)])
    point = killed / "checkpoints" / "resume.pt"
    rc = kill_when([*flags, "--out", str(killed)], point.exists)
    resumed_from = int(torch.load(point, weights_only=False)["sb3"]["num_timesteps"]) if point.exists() else None
    steps = [int(p.stem.split("_")[1]) for p in (killed / "checkpoints").glob("ppo_*_steps.zip")]
    _run([sys.executable, "train.py", "--resume", str(killed), "--no-progress-bar"])
    same = {name: _same(_tensors(clean, name), _tensors(killed, name)) for name in ("model.zip", "best_model.zip")}
    a, b = (pickle.loads((run / "vecnormalize.pkl").read_bytes()) for run in (clean, killed))
    same["vecnormalize.pkl"] = all(np.array_equal(getattr(getattr(a, r), k), getattr(getattr(b, r), k))
                                   for r in ("obs_rms", "ret_rms") for k in ("mean", "var", "count"))
    ea, eb = (json.loads((run / "evaluations.json").read_text()) for run in (clean, killed))
    same["evaluations"] = [(h["timesteps"], h["J"]) for h in ea["history"]] == [
        (h["timesteps"], h["J"]) for h in eb["history"]]
    same["curriculum"] = ea["curriculum"] == eb["curriculum"]
    return {"what": "train.py SIGKILL after a resume point, then --resume", "killed": rc == -signal.SIGKILL,
            "total_timesteps": total, "resumed_from": resumed_from, "progress_at_kill": max(steps, default=0),
            "lost": f"timesteps {resumed_from}..kill redone" if resumed_from is not None else "everything",
            "same": same, "bitwise_same": all(same.values())}


def fault_leaderboard(tmp: Path, quick: bool, suite: str) -> dict:
    policy, after = ("stationary", 10) if quick else ("greedy", 40)
    args = [sys.executable, "evaluate.py", "--leaderboard", "--policy", policy, "--tasks", "small", "--suite", suite,
            "--workers", "1", "--allow-dirty"]  # a fault benchmark, not an entry: run from a checkout being edited too
    clean, killed, cache = tmp / "lb_clean.json", tmp / "lb_killed.json", tmp / "lb_cache"
    _run([*args, "--out", str(clean), "--jobs-cache", str(tmp / "lb_cache0")])

    def cached() -> int:
        files = list(cache.glob("*.jsonl"))
        return len(read_records(files[0])) if files else 0

    rc = kill_when([*args, "--out", str(killed), "--jobs-cache", str(cache)], lambda: cached() >= after)
    kept = cached()
    _run([*args, "--out", str(killed), "--jobs-cache", str(cache)])
    total = len(json.loads(clean.read_text())["episodes"])
    return {"what": f"evaluate.py --leaderboard ({policy} on small) SIGKILL mid-way, run again",
            "killed": rc == -signal.SIGKILL and kept < total, "episodes": total, "cached_at_kill": kept,
            "lost": f"{total - kept} unfinished episodes re-run (none of the {kept} done)",
            "bitwise_same": killed.read_bytes() == clean.read_bytes()}


def fault_references(tmp: Path, quick: bool, suite: str) -> dict:
    policies, after = (["stationary", "random"], 20) if quick else (["greedy", "greedy-avoid", "random"], 60)
    code = ("import sys; from baselines.leaderboard.references import generate; "
            f"generate(sys.argv[1], {suite!r}, tasks=['small'], policies={policies!r}, workers=1)")
    clean, cache = tmp / "ref_clean", tmp / "ref_cache"
    _run([sys.executable, "-c", code, str(clean)])

    def records(folder: Path) -> dict:
        out = {}
        for f in sorted(folder.glob("*.jsonl")):
            out[f.name] = {r["seed"]: {k: v for k, v in r.items() if k != "wall_s"} for r in read_records(f)}
        return out

    rc = kill_when([sys.executable, "-c", code, str(cache)],
                   lambda: sum(len(v) for v in records(cache).values()) >= after)
    kept = sum(len(v) for v in records(cache).values())
    _run([sys.executable, "-c", code, str(cache)])
    want, have = records(clean), records(cache)
    total = sum(len(v) for v in want.values())
    return {"what": f"reference build ({', '.join(policies)} on small) SIGKILL mid-way, run again",
            "killed": rc == -signal.SIGKILL and kept < total, "episodes": total, "cached_at_kill": kept,
            "lost": f"{total - kept} unfinished episodes re-run (none of the {kept} done)",
            "bitwise_same": want == have and json.dumps(want, sort_keys=True) == json.dumps(have, sort_keys=True)}


def fault_ray(tmp: Path, suite: str) -> dict:
    import ray

    ray.shutdown()  # workers of a Ray started earlier in this process would not see the module below
    (tmp / "dieonce.py").write_text(FAULTY_POLICIES)
    marker = tmp / "died"
    sys.path.insert(0, str(tmp))
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(tmp), old) if p)
    try:
        kw = {"policy_kwargs": {"marker": str(marker)}, "tasks": ["small"], "suite_name": suite}
        evaluate_entry("dieonce:DieOnce", [], tmp / "ray_faulty.json", workers=2, backend="ray", **kw)
        died = marker.exists()
        evaluate_entry("dieonce:DieOnce", [], tmp / "ray_clean.json", workers=1, **kw)
    finally:
        ray.shutdown()
        sys.path.remove(str(tmp))
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    return {"what": "Ray worker os._exit()s during an episode (once), task retried", "killed": died,
            "lost": "the dying worker's episode, re-run by Ray (max_retries)",
            "bitwise_same": (tmp / "ray_faulty.json").read_bytes() == (tmp / "ray_clean.json").read_bytes()}


def _refused(entry: dict, base: Path) -> str | None:
    """The one-line refusal of loading ``entry`` from a file in ``base``, or None when it loads."""
    path = base / "tampered.json"
    path.write_text(json.dumps(entry))
    try:
        load_entry(path)
    except EntryError as err:
        return str(err).split(": ", 1)[1]
    finally:
        path.unlink()
    return None


def bench_tamper(tmp: Path, workers: int, entries: Path) -> list[dict]:
    # A copy of the whole leaderboard folder, so the entries' artefact paths resolve and a model file can be damaged.
    shutil.copytree(ROOT / "leaderboard", tmp / "leaderboard", ignore=shutil.ignore_patterns("*.png"))
    base = tmp / "leaderboard" / entries.resolve().relative_to(ROOT / "leaderboard")
    suite = json.loads((entries / "ppo.json").read_text())["evaluation"]["suite"]
    ppo = json.loads((entries / "ppo.json").read_text())
    rows = []
    for name, edit in TAMPERS.items():
        if name == "episodes.J_hard":
            continue
        entry = copy.deepcopy(ppo)
        edit(entry)
        rows.append({"tamper": f"`{name}` edited", "by": "load", "refusal": _refused(entry, base)})
    one = copy.deepcopy(ppo)  # one training run of PPO, retagged heuristic and not provisional
    one["episodes"] = [e for e in one["episodes"] if e["run"] == 0]
    one["artefacts"] = [a for a in one["artefacts"] if a["run"] == 0]
    one["evaluation"].update(runs=1, provisional=False)
    one["method"]["track"] = "heuristic"
    rows.append({"tamper": "1-run PPO entered as heuristic, not provisional", "by": "load",
                 "refusal": _refused(one, base)})
    five = copy.deepcopy(ppo)  # one model played as five "runs"
    five["artefacts"] = [{**a, "run": r} for r in range(5) for a in ppo["artefacts"] if a["run"] == 0]
    five["episodes"] = sorted(({**e, "run": r} for r in range(5) for e in ppo["episodes"] if e["run"] == 0),
                              key=lambda e: (e["task"], e["run"], e["seed"]))
    rows.append({"tamper": "one PPO model entered as 5 runs", "by": "load", "refusal": _refused(five, base)})
    greedy = json.loads((entries / "greedy.json").read_text())
    greedy["episodes"][0]["J_hard"] -= 1.0
    rows.append({"tamper": "a copy of the greedy reference entry, one episode improved", "by": "load",
                 "refusal": _refused(greedy, base)})
    model = next((base / a["path"] / "best_model.zip") for a in ppo["artefacts"] if a["task"] == "small")
    data = bytearray(model.read_bytes())
    data[len(data) // 2] ^= 0xFF
    model.write_bytes(bytes(data))
    rows.append({"tamper": "a model file (seed0/small/best_model.zip, one byte)", "by": "load",
                 "refusal": _refused(ppo, base)})
    # An outside policy's entry, then its module file changed.
    (tmp / "drift18.py").write_text(DRIFT)
    sys.path.insert(0, str(tmp))
    try:
        drift = evaluate_entry("drift18:Drift", [], base / "drift.json", tasks=["small"], provisional=True,
                               workers=workers, suite_name=suite)
        (tmp / "drift18.py").write_text(DRIFT.replace("0.1", "0.2"))
        rows.append({"tamper": "the outside policy's module file (one constant)", "by": "load",
                     "refusal": _refused(drift, base)})
        (tmp / "drift18.py").write_text(DRIFT)
        # A per-episode number: only re-running the episodes catches it (verify).
        drift["episodes"][5]["J_hard"] -= 1e-6
        (base / "drift.json").write_text(json.dumps(drift))
        mismatch = verify_entry(base / "drift.json", workers=workers)
        rows.append({"tamper": "one episode's J_hard (−1e-6)", "by": "verify", "refusal": mismatch})
    finally:
        sys.path.remove(str(tmp))
    return rows


def bench_fuzz(n: int, entries: Path) -> list[dict]:
    rows = []
    for name in FUZZED:
        r = fuzz(entries / name, n=n, seed=0)
        rows.append({"entry": name, **{k: r[k] for k in ("cases", "refused", "accepted", "crashed", "wrote")},
                     "by_kind": r["by_kind"], "crashes": r["crashes"]})
    return rows


def render(r: dict) -> str:
    """The docs tables of a results dict."""
    lines = [measured(r) + f" (faults on {r['suite']}; tampered and fuzzed: `{r['entries']}`):", ""]
    if "faults" in r:
        lines += ["| fault injected | killed mid-way | what was lost | result bitwise the same |", "|---|---|---|---|"]
        for f in r["faults"]:
            lines.append(f"| {f['what']} | {'yes' if f['killed'] else 'no (finished first)'} | {f['lost']} | "
                         f"{'yes' if f['bitwise_same'] else 'NO'} |")
        train = next((f for f in r["faults"] if "same" in f), None)
        if train:
            lines += ["", f"Training: {train['total_timesteps']} timesteps, resumed from timestep "
                      f"{train['resumed_from']} (SB3's periodic checkpoints had reached {train['progress_at_kill']}); "
                      f"compared: {', '.join(k for k, v in train['same'].items() if v)} (parameters and optimiser "
                      "state tensor by tensor, VecNormalize statistics, every evaluation's J, the curriculum's α "
                      "history). The zip files themselves differ in their timestamps and wall times only.", ""]
    if "tamper" in r:
        lines += ["| entry tampered | refused by | refusal (one line) |", "|---|---|---|"]
        for t in r["tamper"]:
            said = (t["refusal"] or "ACCEPTED").replace("|", "\\|")
            lines.append(f"| {t['tamper']} | {t['by'] if t['refusal'] else '–'} | {said[:160]} |")
        lines.append("")
    if "fuzz" in r:
        lines += ["| fuzzed entry | cases | refused (one line) | accepted (valid) | crashed | files written |",
                  "|---|---|---|---|---|---|"]
        for f in r["fuzz"]:
            lines.append(f"| {f['entry']} | {f['cases']} | {f['refused']} | {f['accepted']} | {f['crashed']} | "
                         f"{f['wrote']} |")
        kinds = r["fuzz"][0]["by_kind"]
        lines += ["", "Mutations (cycled, seeded): " + ", ".join(kinds) + ". Accepted cases are edits the schema "
                  "allows (e.g. a training block's free-form hyperparameters, an episode's extra field)."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--fuzz", type=int, default=500, help="fuzz cases per entry (--quick: 30)")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    parser.add_argument("--entries", default=str(ROOT / "leaderboard" / "entries"),
                        help="the board tampered and fuzzed")
    parser.add_argument("--suite", default=DEFAULT_SUITE, help="the suite the faults' evaluations run on")
    add_output_args(parser, "bench_faults", quick="tiny training and evaluations, 30 fuzz cases per entry (CI)")
    a = parser.parse_args()
    sections = parse_sections(parser, a.sections, SECTIONS)
    check_at_least(parser, {"--workers": a.workers, "--fuzz": a.fuzz})
    entries = Path(a.entries)
    if "tamper" in sections or "fuzz" in sections:
        missing = [n for n in ("ppo.json", *FUZZED) if not (entries / n).is_file()]
        if missing:
            parser.error(f"argument --entries: {a.entries} has no {missing[0]}; accepted: a board with {FUZZED}")
    results = {**provenance("bench_faults.py", sys.argv[1:]), "quick": a.quick, "suite": a.suite,
               "entries": str(entries.resolve().relative_to(ROOT))}
    with tempfile.TemporaryDirectory() as scratch:
        tmp = Path(scratch)
        if "faults" in sections:
            results["faults"] = [fault_train(tmp, a.quick), fault_leaderboard(tmp, a.quick, a.suite),
                                 fault_references(tmp, a.quick, a.suite), fault_ray(tmp, a.suite)]
        if "tamper" in sections:
            results["tamper"] = bench_tamper(tmp, a.workers, entries)
        if "fuzz" in sections:
            results["fuzz"] = bench_fuzz(30 if a.quick else a.fuzz, entries)
    table = render(results)
    print(table)
    publish("bench_faults", results, table, a.out, a.quick)


if __name__ == "__main__":
    main()
