"""The recovery loop: nominal attempt -> belief -> (probe | commit) until done.

It is written against an abstract executor, so the geometric oracle, the MuJoCo twin and the
real robot all plug in unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from .memory import VisualMemory
from .policies import Policy
from .types import LANDED_GRASP, Grasp, GraspOutcome, Probe, ProbeOutcome, VerticalProbe


class Executor(Protocol):
    def execute_probe(self, probe: Probe) -> ProbeOutcome: ...

    def execute_grasp(self, grasp: Grasp) -> GraspOutcome: ...


@dataclass
class StepRecord:
    """One step of an episode, with what a log line and a plot need."""

    index: int
    kind: str  # "nominal" | "probe" | "grasp"
    action: dict
    outcome: dict
    belief: dict | None = None
    coverage: float | None = None
    reason: str = ""
    info: dict = field(default_factory=dict)
    plan_s: float = 0.0  # planner time spent deciding this step

    def to_dict(self) -> dict:
        return {"index": self.index, "kind": self.kind, "action": self.action, "outcome": self.outcome,
                "belief": self.belief, "coverage": self.coverage, "reason": self.reason,
                "info": self.info, "plan_s": round(self.plan_s, 5)}


@dataclass
class RecoveryResult:
    method: str
    steps: list[StepRecord]
    final_grasp: Grasp
    final_outcome: GraspOutcome
    probes: int
    wall_s: float

    @property
    def lifted(self) -> bool:
        return self.final_outcome.lifted

    def to_dict(self) -> dict:
        return {"method": self.method, "probes": self.probes, "lift_success": self.lifted,
                "executed_grasp": self.final_grasp.to_dict(), "wall_s": round(self.wall_s, 4),
                "steps": [s.to_dict() for s in self.steps]}


StepHook = Callable[[StepRecord, Policy], None]


def run_recovery(policy: Policy, executor: Executor, memory: VisualMemory,
                 on_step: StepHook | None = None) -> RecoveryResult:
    """Run one episode after the (hidden) perturbation. Probes count after the nominal attempt.
    ``on_step(step, policy)``: called as each step is recorded, the belief updated by its
    outcome (a live view, the belief trace); it must not change the policy."""
    t0 = time.perf_counter()
    stale = memory.stale_grasp
    nominal = executor.execute_grasp(stale)
    steps = [StepRecord(0, "nominal", stale.to_dict(), nominal.to_dict())]
    if nominal.lifted or not policy.recovers:
        if on_step is not None:
            on_step(steps[0], policy)
        return RecoveryResult(policy.name, steps, stale, nominal, 0, time.perf_counter() - t0)
    tp = time.perf_counter()
    policy.begin(memory, nominal)
    steps[0].belief = policy.belief_summary()
    steps[0].plan_s = time.perf_counter() - tp
    if on_step is not None:
        on_step(steps[0], policy)
    probes = 0
    while True:
        tp = time.perf_counter()
        decision = policy.decide(force_commit=probes >= policy.budget)
        plan_s = time.perf_counter() - tp
        if decision.commits:
            outcome = executor.execute_grasp(decision.grasp)
            landed = outcome.descent.hit and policy.retries_landed_grasp and probes < policy.budget
            if landed:  # the fingers came down on the object: that descent was a vertical probe
                tp = time.perf_counter()
                policy.observe(VerticalProbe(decision.grasp, decision.grasp.z + memory.finger.approach_height,
                                             LANDED_GRASP), outcome.descent)
                plan_s += time.perf_counter() - tp
                probes += 1
            steps.append(StepRecord(len(steps), "grasp", decision.grasp.to_dict(), outcome.to_dict(),
                                    policy.belief_summary(), decision.coverage, decision.reason,
                                    {**decision.info, "landed_and_observed": True} if landed else decision.info, plan_s))
            if on_step is not None:
                on_step(steps[-1], policy)
            if not landed:
                return RecoveryResult(policy.name, steps, decision.grasp, outcome, probes, time.perf_counter() - t0)
            continue
        outcome = executor.execute_probe(decision.probe)
        tp = time.perf_counter()
        policy.observe(decision.probe, outcome)
        plan_s += time.perf_counter() - tp
        probes += 1
        steps.append(StepRecord(len(steps), "probe", decision.probe.to_dict(), outcome.to_dict(),
                                policy.belief_summary(), decision.coverage, decision.reason,
                                decision.info, plan_s))
        if on_step is not None:
            on_step(steps[-1], policy)
