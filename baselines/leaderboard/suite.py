"""The frozen benchmark suite: tasks with every ``PEConfig`` field pinned, disjoint seed sets, oracle settings.

A suite is a JSON file shipped as package data (``baselines/leaderboard/suites/<name>.json``). Its
content hash (SHA-256 of the canonical JSON) is registered in ``SUITE_HASHES``; loading a suite whose
file no longer matches its registered hash raises, so a frozen suite cannot change silently: any
change that can move J is a new suite version (and, for the env's own laws, a new ``ENV_VERSION``).

A suite names the registered policy behind each reference (``reference_policies``) and pins every
reference's constructor arguments per task (``tasks.<task>.<reference>``, e.g. the oracle's solver
settings), so that no default in the code can move a frozen reference. pe-bench-v1 predates both keys:
its oracle is ``oracle-v1`` (the solver frozen under that name) with the task's ``oracle`` settings.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from pe_env.config import PEConfig
from pe_env.env import ENV_VERSION

__all__ = ["DEFAULT_SUITE", "SUITE_HASHES", "SeedRange", "Suite", "Task", "canonical_hash", "load_suite"]

SUITES_DIR = Path(__file__).resolve().parent / "suites"
DEFAULT_SUITE = "pe-bench-v2"
# name -> SHA-256 of the canonical JSON of the frozen file; a new suite version adds a line, never edits one.
SUITE_HASHES: dict[str, str] = {
    "pe-bench-v1": "a171f70ee4717701acfd27e2afa1d010ce24cae4001348fcf916f05146acf213",
    "pe-bench-v2": "6d8506309fe00774c67c6aa8c26ea564846572cbe28260accbbee29149d9c9cd",
}
# Suites written before ``reference_policies`` existed: reference name -> registered policy.
_LEGACY_REFERENCE_POLICIES = {"pe-bench-v1": {"oracle": "oracle-v1"}}


def canonical_hash(payload: Any) -> str:
    """SHA-256 hex digest of ``payload`` as canonical JSON (sorted keys, no spaces, UTF-8)."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class SeedRange:
    """The consecutive seeds ``first`` .. ``first + count − 1``."""

    first: int
    count: int

    @property
    def seeds(self) -> range:
        """The seeds as a range."""
        return range(self.first, self.first + self.count)

    @property
    def last(self) -> int:
        """The last seed."""
        return self.first + self.count - 1


@dataclass(frozen=True)
class Task:
    """One task: a game (every config field pinned), fixed start, its test and dev seeds, its references' settings.

    ``reference_kwargs`` maps a reference name to its constructor arguments on this task (the oracle's
    solver settings, the tuned greedy's knobs); a reference not named there takes none.
    """

    name: str
    config: PEConfig
    test: SeedRange
    dev: SeedRange
    reference_kwargs: dict[str, dict[str, Any]]

    @property
    def oracle(self) -> dict[str, Any]:
        """The oracle reference's pinned settings on this task."""
        return dict(self.reference_kwargs.get("oracle", {}))


@dataclass(frozen=True)
class Suite:
    """A loaded, hash-checked suite (see the module docstring)."""

    name: str
    env_version: int
    tasks: dict[str, Task]
    seed_sets: dict[str, SeedRange]
    references: tuple[str, ...]
    reference_policies: dict[str, str]
    anchors: tuple[str, str]
    rank_min_gap: float
    sha256: str
    raw: dict[str, Any]

    def task(self, name: str) -> Task:
        """The task called ``name``; ValueError naming the accepted ones otherwise."""
        if name not in self.tasks:
            raise ValueError(f"task={name!r} is invalid; accepted: {sorted(self.tasks)} ({self.name})")
        return self.tasks[name]

    def reference_policy(self, reference: str) -> str:
        """The registered policy that plays ``reference`` in this suite."""
        if reference not in self.references:
            raise ValueError(f"reference={reference!r} is invalid; accepted: {list(self.references)} ({self.name})")
        return self.reference_policies[reference]

    def check_training_seeds(self, first: int, count: int) -> None:
        """Raise ValueError unless the training seeds first .. first+count−1 lie in the ``train`` set."""
        train = self.seed_sets["train"]
        if first < train.first or first + count - 1 > train.last:
            raise ValueError(
                f"training seeds {first}..{first + count - 1} are invalid; accepted: within the suite's train "
                f"set {train.first}..{train.last} ({self.name}: dev seeds {self.seed_sets['dev'].first}.., "
                f"test seeds {self.seed_sets['test'].first}.. are held out)")


def _range(d: dict[str, int]) -> SeedRange:
    return SeedRange(int(d["first"]), int(d["count"]))


@cache
def load_suite(name: str = DEFAULT_SUITE) -> Suite:
    """Load, hash-check and validate the suite ``name``.

    Raises:
        ValueError: unknown suite, a file that differs from its registered hash, seed sets that
            overlap, a task seed range outside its set, or a suite frozen for another env version.
    """
    if name not in SUITE_HASHES:
        raise ValueError(f"suite={name!r} is invalid; accepted: {sorted(SUITE_HASHES)}")
    raw = json.loads((SUITES_DIR / f"{name}.json").read_text())
    digest = canonical_hash(raw)
    if digest != SUITE_HASHES[name]:
        raise ValueError(f"suite {name} differs from its frozen content (sha256 {digest}, registered "
                         f"{SUITE_HASHES[name]}); a changed suite needs a new version")
    if raw["env_version"] != ENV_VERSION:
        raise ValueError(f"suite {name} is frozen for env v{raw['env_version']}; this pe_env is v{ENV_VERSION}")
    sets = {k: _range(v) for k, v in raw["seed_sets"].items()}
    spans = sorted((s.first, s.last, k) for k, s in sets.items())
    for (_, last, k1), (first, _, k2) in zip(spans, spans[1:]):
        if first <= last:
            raise ValueError(f"suite {name}: seed sets {k1} and {k2} overlap")
    tasks = {}
    for tname, t in raw["tasks"].items():
        kwargs = {ref: dict(t[ref]) for ref in raw["references"] if ref in t}
        task = Task(tname, PEConfig(**t["config"]), _range(t["test_seeds"]), _range(t["dev_seeds"]), kwargs)
        for kind, rng in (("test", task.test), ("dev", task.dev)):
            if rng.first < sets[kind].first or rng.last > sets[kind].last:
                raise ValueError(f"suite {name}: task {tname}'s {kind} seeds lie outside the {kind} set")
        tasks[tname] = task
    score = raw["score"]
    policies = {ref: ref for ref in raw["references"]}
    policies.update(raw.get("reference_policies", _LEGACY_REFERENCE_POLICIES.get(name, {})))
    return Suite(name=raw["suite"], env_version=raw["env_version"], tasks=tasks, seed_sets=sets,
                 references=tuple(raw["references"]), reference_policies=policies,
                 anchors=(score["zero"], score["one"]),
                 rank_min_gap=float(score["rank_min_gap"]), sha256=digest, raw=raw)
