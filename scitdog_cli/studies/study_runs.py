"""The runs of a study (``scitdog sensitivity``, ``scitdog design``): planned per point of the
parameter space, run through the one executor, stored as they finish, reused on the next start.

A study evaluates many points; at each point each of its controllers runs with each of its noise
seeds. :class:`StudyRunner` turns them into :class:`~.plan.RunRequest` objects (the parameter
values as ``--set`` overrides; the config hash exactly as ``run_experiment`` computes it, the
robot overrides included), looks each hash up in the study's :class:`RunStore`, and sends the
missing runs to :func:`.executor.execute` (batched engine, metrics from memory, no MCAP unless
``logs``; ``--jobs``, ``--executor dask``). Each run's metrics are appended to the store as soon as
the executor hands the run back (``on_outcome``), one JSON line per run, so a killed study keeps
every run that finished and the next start runs only the rest. As everywhere in scitdog, reuse is
by config hash: code changes are not part of it (``--fresh`` starts the store over).

Protocols: a drop (every controller falls from the same height) is one run per controller and
seed. A matched touchdown speed searches each controller's push peak at each point on the first
seed (:func:`.study.match_push_peak`, every point and controller searching in the same batches),
then runs the other seeds at that peak.
"""
from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import Project
from .executor import DEFAULT_BATCH, execute
from .plan import make_request
from .study import match_push_peak

#: the metrics a study keeps per run (the headline metrics of a landing and what they depend on)
KEEP_METRICS = ("knee_load_avg_peak_Nm", "com_drop_from_ref_max_m", "com_dip_below_stand_m", "touchdown_speed_mps",
                "knee_load_avg_peak_compliant_Nm", "knee_load_fluct_rms_Nm", "knee_load_static_Nm", "com_static_sag_m",
                "wire_torque_max_landing_Nm", "landing_settle_time_s", "flight", "upright", "t_impact_s",
                "jump_height_m")


class RunStore:
    """A study's finished runs, one JSON object per line (``runs.jsonl``), by config hash.

    A line that does not parse (the process was killed while writing it) is skipped, so the
    run is simply done again. :meth:`add` appends and flushes one line per run."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.records: dict[str, dict] = {}
        self.skipped = 0
        if self.path.is_file():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                try:
                    r = json.loads(line)
                    self.records[str(r["hash"])] = r
                except (ValueError, KeyError, TypeError):
                    self.skipped += 1

    def get(self, config_hash: str) -> dict | None:
        return self.records.get(config_hash)

    def add(self, record: dict) -> None:
        self.records[str(record["hash"])] = record
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record, default=_plain) + "\n")
            f.flush()

    def clear(self) -> None:
        self.records.clear()
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass

    def __len__(self) -> int:
        return len(self.records)


def _plain(x: Any) -> Any:
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def _finite_or_none(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


@dataclass
class Job:
    """One controller's runs at one point: the ``key`` the caller knows it by, the controller,
    its overrides (the study's fixed ones and the point's), the seeds."""

    key: Hashable
    controller: str
    overrides: list = field(default_factory=list)
    seeds: list = field(default_factory=list)


@dataclass
class RunStats:
    """What a study ran: runs asked, found in the store, run now (and failed), the executor's
    wall time and the simulated time of the runs it ran."""

    asked: int = 0
    stored: int = 0
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    run_wall_s: float = 0.0
    #: CPU time of this process and its finished worker processes while the executor ran (what
    #: the runs cost whatever else the machine runs: on n free cores, runs/s ~ n x ran / cpu_s)
    cpu_s: float = 0.0

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["runs_per_s"] = self.ran / self.wall_s if self.wall_s > 0 else None
        d["sim_s_per_wall_s"] = self.sim_s / self.wall_s if self.wall_s > 0 else None
        d["runs_per_cpu_s"] = self.ran / self.cpu_s if self.cpu_s > 0 else None
        return d


def cpu_now() -> float:
    """CPU seconds of this process and of its children that have ended (the executor's pool)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


class StudyRunner:
    """Runs :class:`Job` objects of one study through the executor (see the module docstring)."""

    def __init__(self, project, experiment: str, store: RunStore, *, protocol=None, jobs: int = 2,
                 executor: str = "local", scheduler: str | None = None, batch: int | None = None, threads: int | None = None,
                 logs: bool = False, log_dir: Path | None = None, progress: bool = False,
                 note: Callable[[str], None] | None = None):
        self.project, self.experiment, self.store = project, experiment, store
        self.protocol = protocol
        self.exec_kw: dict[str, Any] = {"jobs": int(jobs), "executor": executor, "scheduler": scheduler, "threads": None if threads is None else int(threads)}

        self.batch = DEFAULT_BATCH if batch is None else max(1, int(batch))
        self.logs = bool(logs)
        self.log_dir = Path(log_dir) if log_dir else store.path.parent / "runs"
        self.progress = progress
        self.note = note or (lambda s: None)
        self.stats = RunStats()
        self._projects: dict[str, Any] = {}

    # ------------------------------------------------------------------ planning
    def project_for(self, overrides) -> Any:
        """The project with a point's robot overrides (what the run's config hash is made of),
        one per distinct set of robot overrides."""
        rob = [(k, v) for k, v in overrides if k.startswith("robot.")]
        key = json.dumps(rob, sort_keys=True, default=str)
        p = self._projects.get(key)
        if p is None:
            if len(self._projects) > 256:
                self._projects.clear()
            p = self._projects[key] = Project.load(self.project.root, overrides=rob) if rob else self.project
        return p

    def request(self, controller: str, overrides, seed: int):
        return make_request(self.project_for(overrides), self.experiment, controller, list(overrides), seed=int(seed))

    # ------------------------------------------------------------------ running
    def run_requests(self, reqs: list) -> list[dict | None]:
        """The stored record of every request (run now what the store does not have)."""
        self.stats.asked += len(reqs)
        missing, seen = [], set()
        for r in reqs:
            if self.store.get(r.config_hash) is None and r.config_hash not in seen:
                seen.add(r.config_hash)
                missing.append(r)
        self.stats.stored += len(reqs) - len(missing)
        if missing:
            def keep(o) -> None:
                r = o.request
                m = o.metrics or {}
                rec = {"hash": r.config_hash, "controller": r.controller, "seed": r.seed,
                       "metrics": {k: _finite_or_none(m.get(k)) for k in KEEP_METRICS if k in m},
                       "error": o.error, "wall_s": o.wall_s, "sim_s": o.sim_s,
                       "overrides": [[k, v] for k, v in r.overrides]}
                self.store.add(rec)
                self.stats.ran += 1
                self.stats.failed += int(bool(o.error))
                self.stats.sim_s += float(o.sim_s or 0.0)
                self.stats.run_wall_s += float(o.wall_s or 0.0)

            t0, c0 = time.perf_counter(), cpu_now()
            execute(self.project, missing, self.log_dir, reuse=self.logs, progress=self.progress,
                    quiet=not self.progress, note=None, batch=self.batch, logs=self.logs, on_outcome=keep,
                    **self.exec_kw)
            self.stats.wall_s += time.perf_counter() - t0
            self.stats.cpu_s += cpu_now() - c0
        return [self.store.get(r.config_hash) for r in reqs]

    def metrics(self, jobs: list[Job]) -> dict[Hashable, list[dict | None]]:
        """Per job, the kept metrics of each seed's run (None: the run failed)."""
        if self.protocol is not None and self.protocol.type == "matched_touchdown_speed":
            return self._matched(jobs)
        reqs, where = [], []
        for j in jobs:
            for s in j.seeds:
                reqs.append(self.request(j.controller, j.overrides, s))
                where.append(j.key)
        out: dict[Hashable, list[dict | None]] = {j.key: [] for j in jobs}
        for key, rec in zip(where, self.run_requests(reqs), strict=True):
            out[key].append(None if rec is None or rec.get("error") else rec["metrics"])
        return out

    def _matched(self, jobs: list[Job]) -> dict[Hashable, list[dict | None]]:
        """Each job's push peak for the protocol's touchdown speed on its first seed (all jobs
        searching together), then every seed at that peak."""
        target = float(self.protocol.touchdown_speed_mps)
        tol = float(self.protocol.tolerance_rel) * target
        by_key = {j.key: j for j in jobs}
        seen: dict[tuple, dict | None] = {}

        def run_batch(peaks: dict) -> dict:
            reqs = [self.request(by_key[k].controller, [*by_key[k].overrides, ("inputs.peak_N", p)],
                                 by_key[k].seeds[0]) for k, p in peaks.items()]
            recs = self.run_requests(reqs)
            out = {}
            for (k, p), rec in zip(peaks.items(), recs, strict=True):
                m = None if rec is None or rec.get("error") else rec["metrics"]
                seen[(k, p)] = m
                v = (m or {}).get("touchdown_speed_mps")
                out[k] = math.nan if v is None else float(v)
            return out

        keys: list[Any] = list(by_key)
        found: dict[Any, dict] = match_push_peak(run_batch, keys, target, tol=tol)
        rest, where = [], []
        for k, j in by_key.items():
            for s in j.seeds[1:]:
                rest.append(self.request(j.controller, [*j.overrides, ("inputs.peak_N", found[k]["peak_N"])], s))
                where.append(k)
        recs = self.run_requests(rest) if rest else []
        out: dict[Hashable, list[dict | None]] = {}
        for k, f in found.items():
            m = seen.get((k, f["peak_N"])) if f["converged"] else None
            out[k] = [None if m is None else {**m, "matched_peak_N": f["peak_N"]}]
        for k, rec in zip(where, recs, strict=True):
            ok = found[k]["converged"] and rec is not None and not rec.get("error")
            out[k].append({**rec["metrics"], "matched_peak_N": found[k]["peak_N"]} if ok and rec else None)
        return out
