"""Tampered and fuzzed entries: what ``load_entry`` and ``verify`` must refuse, for the tests and the fault benchmark.

``TAMPERS`` edits one rank-deciding field of a valid entry the way a submitter gaming the board would;
``mutations`` draws seeded random damage (dropped, retyped, NaN, huge and duplicated fields, swapped
seeds) as entry file text; ``fuzz`` feeds them to the loader and counts what it refused, accepted, or
crashed on (anything but a one-line ``EntryError``). ``FAULTY_POLICIES`` (a module's source: a policy
that kills its own process once, one that returns NaN once) and ``RESUME_HP`` (a tiny PPO on ``small``
carrying every piece of state a resume restores) are the injected faults of the tests and ``bench_faults``;
``kill_when`` is their SIGKILL: a child process killed the moment a condition holds.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from baselines.leaderboard.entries import EntryError, load_entry

ROOT = Path(__file__).resolve().parents[1]


def kill_when(cmd: list[str], ready: Callable[[], bool], limit_s: float = 600.0,
              env: dict[str, str] | None = None) -> int:
    """Start ``cmd`` in the repository root, SIGKILL it as soon as ``ready()`` holds (or it has run ``limit_s``
    seconds); its return code: −9 when it was killed, its own when it ended first."""
    child = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + limit_s
    try:
        while child.poll() is None and time.monotonic() < deadline and not ready():
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=60)
    return child.returncode

__all__ = ["FAULTY_POLICIES", "MUTATIONS", "RESUME_HP", "TAMPERS", "fuzz", "kill_when", "mutations"]

# A module of two faulty policies, written to a file on the import path by the tests that use it.
FAULTY_POLICIES = """import os
from pathlib import Path

import numpy as np
from baselines.policies.base import Policy


class DieOnce(Policy):
    name = "die-once"
    track = "heuristic"

    def __init__(self, marker):
        self.marker = Path(marker)

    def reset(self, info, seed=None):
        if seed == 20002 and not self.marker.exists():  # the first worker to play seed 20002 dies with it
            self.marker.write_text(str(os.getpid()))
            os._exit(1)

    def act(self, obs, t):
        return np.full((obs.shape[0], 2), 0.2)


class NaNOnce(Policy):
    name = "nan-once"
    track = "heuristic"

    def reset(self, info, seed=None):
        self.seed = seed

    def act(self, obs, t):
        return np.full((obs.shape[0], 2), np.nan if self.seed == 20005 and t > 0.1 else 0.0)
"""

# A tiny PPO on 'small' with every piece of state a resume must carry: the centralised critic, the
# smooth-cost curriculum (α changes mid-run), VecNormalize, evaluations and several checkpoints.
RESUME_HP = """small:
  n_envs: 2
  policy: MlpPolicy
  agent_ids: true
  sort_targets: assigned
  reward: difference
  critic: state
  curriculum: {alpha_start: 1.0, alpha_end: 100.0, smooth_fraction: 0.5}
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
  n_steps: 16
  batch_size: 32
  n_epochs: 2
  learning_rate: lin_5.0e-4
  policy_kwargs: {net_arch: {pi: [32], vf: [32]}, activation_fn: tanh}
"""

Entry = dict[str, Any]


def _retrack(e: Entry) -> None:
    e["method"]["track"] = {"learned": "heuristic", "heuristic": "planner", "planner": "heuristic"}[
        e["method"]["track"]]


def _swap_seeds(e: Entry) -> None:
    a, b = e["episodes"][0], e["episodes"][1]
    a["seed"], b["seed"] = b["seed"], a["seed"]


def _drop_run(e: Entry) -> None:
    e["evaluation"]["runs"] = max(1, e["evaluation"]["runs"] - 1)


# name -> edit of one field that decides rank or status (each leaves the file schema-valid).
TAMPERS: dict[str, Callable[[Entry], None]] = {
    "method.track": _retrack,
    "method.uses_privileged_info": lambda e: e["method"].update(uses_privileged_info=not e["method"]
                                                                ["uses_privileged_info"]),
    "method.reference": lambda e: e["method"].update(reference=True),
    "evaluation.runs": _drop_run,
    "evaluation.provisional": lambda e: e["evaluation"].update(provisional=not e["evaluation"]["provisional"]),
    "evaluation.partial": lambda e: e["evaluation"].update(partial=not e["evaluation"]["partial"]),
    "evaluation.suite": lambda e: e["evaluation"].update(suite="pe-bench-v0"),
    "evaluation.suite_sha256": lambda e: e["evaluation"].update(suite_sha256="0" * 64),
    "evaluation.tasks": lambda e: e["evaluation"].update(tasks=e["evaluation"]["tasks"][:-1]),
    "episodes.seed": _swap_seeds,
    "episodes.J_hard": lambda e: e["episodes"][0].update(J_hard=e["episodes"][0]["J_hard"] - 1.0),
}


def _paths(x: Any, prefix: tuple = ()) -> Iterator[tuple]:
    yield prefix
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(x, list):
        for i, v in enumerate(x[:3]):  # the first few items stand for the rest (episodes are alike)
            yield from _paths(v, (*prefix, i))


def _get(x: Any, path: tuple) -> Any:
    for p in path:
        x = x[p]
    return x


_OTHER_TYPES = (None, True, 0, -1, 1.5, "x", [], {}, [1, 2], {"a": 1})
_NAN, _DUP = "__NaN__", "__duplicate__"


def _retype(value: Any, rng: np.random.Generator) -> Any:
    choices = [v for v in _OTHER_TYPES if type(v) is not type(value)]
    return copy.deepcopy(choices[int(rng.integers(len(choices)))])


def _huge(rng: np.random.Generator) -> Any:
    return [10 ** 40, -(10 ** 40), "x" * 100_000, list(range(20_000)), 2 ** 63][int(rng.integers(5))]


MUTATIONS = ("drop", "retype", "nan", "huge", "duplicate", "swap_seeds")


def mutations(entry: Entry, n: int, seed: int) -> Iterator[tuple[str, str, str]]:
    """``n`` seeded mutations of ``entry``, cycling through ``MUTATIONS``.

    Yields:
        (kind, the mutated JSON path as text, the entry file's text).
    """
    rng = np.random.default_rng(seed)
    blocks = [k for k in entry]
    for k in range(n):
        kind = MUTATIONS[k % len(MUTATIONS)]
        e = copy.deepcopy(entry)
        if kind == "swap_seeds":
            eps = e["episodes"]
            for _ in range(100):  # two episodes with different seeds (the same seed swapped changes nothing)
                i, j = (int(v) for v in rng.choice(len(eps), size=2, replace=False))
                if eps[i]["seed"] != eps[j]["seed"]:
                    break
            eps[i]["seed"], eps[j]["seed"] = eps[j]["seed"], eps[i]["seed"]
            yield kind, f"episodes[{i}].seed <-> episodes[{j}].seed", json.dumps(e, indent=1, sort_keys=True)
            continue
        block = blocks[int(rng.integers(len(blocks)))]
        paths = list(_paths(e[block], (block,)))
        path = paths[int(rng.integers(len(paths)))]
        parent, key = (_get(e, path[:-1]), path[-1]) if len(path) > 1 else (e, path[0])
        where = ".".join(str(p) for p in path)
        if kind == "drop":
            if isinstance(parent, list):
                parent.pop(key)
            else:
                del parent[key]
        elif kind == "retype":
            parent[key] = _retype(parent[key], rng)
        elif kind == "nan":
            parent[key] = _NAN
        elif kind == "huge":
            parent[key] = _huge(rng)
        elif kind == "duplicate":  # the key twice in one object: plain json.loads would keep the last silently
            obj, name = (parent, key) if isinstance(parent, dict) else (e, block)
            obj[_DUP] = _retype(obj[name], rng)
        text = json.dumps(e, indent=1, sort_keys=True).replace(f'"{_NAN}"', ["NaN", "Infinity", "1e999"][k % 3])
        if kind == "duplicate":
            text = text.replace(f'"{_DUP}"', json.dumps(name), 1)
        yield kind, where, text


def fuzz(entry_file: str | Path, n: int = 500, seed: int = 0) -> dict[str, Any]:
    """Load ``n`` mutations of ``entry_file`` with ``load_entry`` and count the outcomes.

    Each mutated file sits in a scratch folder that mirrors the entry's surroundings (the folders its
    artefact paths climb to are rebuilt with links to their contents), so artefact paths resolve as
    they do for the real file.

    Returns:
        {"cases", "refused", "accepted", "crashed", "by_kind": {kind: {refused, accepted, crashed}},
        "crashes": the first few (kind, path, error), "wrote": files the loader left behind (must be 0)}.
    """
    entry_file = Path(entry_file).resolve()
    entry = json.loads(entry_file.read_text())
    out = {"cases": 0, "refused": 0, "accepted": 0, "crashed": 0, "wrote": 0,
           "by_kind": {k: {"refused": 0, "accepted": 0, "crashed": 0} for k in MUTATIONS}, "crashes": []}
    ups = max((Path(a["path"]).parts.count("..") for a in entry.get("artefacts", [])), default=0)
    chain = [entry_file.parent, *list(entry_file.parent.parents)[:ups]]  # the entry's folder, then upwards
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        for here, down in zip(chain[:0:-1], chain[-2::-1]):  # from the top: link all but the way down
            for child in here.iterdir():
                if child != down:
                    os.symlink(child, folder / child.name)
            folder = folder / down.name
            folder.mkdir()
        target = folder / entry_file.name
        for kind, where, text in mutations(entry, n, seed):
            target.write_text(text)
            outcome = "accepted"
            try:
                load_entry(target)
            except EntryError as err:
                outcome = "refused" if "\n" not in str(err) else "crashed"
                error = str(err)
            except Exception as err:  # noqa: BLE001 (counting what the loader failed to turn into EntryError)
                outcome, error = "crashed", f"{type(err).__name__}: {err}"
            if outcome == "crashed" and len(out["crashes"]) < 5:
                out["crashes"].append({"kind": kind, "path": where, "error": error[:300]})
            out[outcome] += 1
            out["by_kind"][kind][outcome] += 1
            out["cases"] += 1
            left = [p.name for p in folder.iterdir()]
            out["wrote"] += len(left) - 1 + (target.read_text() != text)
    return out
