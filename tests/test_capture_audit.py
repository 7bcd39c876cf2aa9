"""The CPU twin of the CUDA-graph capture (``tests/capture_audit.py``): every VMAS-like task's
captured step body (``GraphedEnvStep._pass``, resets inside) runs no capture-illegal operation;
FlockSteer, which captures on the card, is the control; and the audit itself flags each kind of
illegal operation (and not the legal look-alikes) at the project line that runs it, and each
floating-point sum by atomics (``ORDER``: a captured step then differs from the eager one in the
last bits, as VmasPassage's and VmasTag's contact sums by ``index_add`` did on an H100)."""

from __future__ import annotations

import pytest
import rdpe_envs
import torch
from capture_audit import (
    COPY,
    CPU_ONLY,
    GENERATOR,
    ORDER,
    ROOT,
    SCALAR,
    SHAPE,
    SYNC,
    CaptureAudit,
    audit_env_step,
)
from rdpe_envs.vmas_like import VMAS_TASKS
from rdpe_envs.vmas_like.navigation import VmasNavigation
from rdpe_envs.vmas_like.physics import Physics

pytestmark = pytest.mark.fast


def _cover_a_target(core) -> None:
    """Discovery: every agent on the first target, so that the recorded pass moves a covered
    target (its CPU-only shortcut skips the device path when none is covered)."""
    st, n = core.sim.state, core.task.n_agents
    first = core.task_state["targets"][:, :1].to(st.dtype)
    core.sim.state = st.replace(pos=torch.cat([first.expand(-1, n, -1), st.pos[:, n:]], 1))


PREPARE = {"VmasDiscovery": _cover_a_target}


@pytest.mark.parametrize("name", sorted(VMAS_TASKS))
def test_the_vmas_like_captured_step_runs_no_capture_illegal_op(name):
    audit = audit_env_step(VMAS_TASKS[name], prepare=PREPARE.get(name))
    assert not audit.findings, f"{name}:\n{audit.report()}"


def test_per_agent_done_and_batch_cull_steps_too():
    for make in (lambda: VmasNavigation(per_agent_done=True), lambda: VMAS_TASKS["VmasPassage"](vmas_batch_cull=True)):
        audit = audit_env_step(make)
        assert not audit.findings, audit.report()


def test_flock_steer_the_control_reports_nothing():
    """FlockSteer captures on the card: the audit must find nothing there (its CPU-only branches,
    the neighbor tables' reuse and the cell counts, are kept apart)."""
    audit = audit_env_step(lambda: rdpe_envs.FlockSteer(num_particles=64, neighbor_method="padded"))
    assert not audit.findings, audit.report()
    assert {where.split(" in ")[1] for where in audit.cpu_only} == {"_same", "_dense_runs"}


@pytest.mark.parametrize("name", ["Herding", "EpidemicContainment", "Flocking"])
def test_the_other_tasks_captured_on_the_card_report_nothing_but_cpu_scalars(name):
    """Also captured on the card (tests/test_cuda.py, an H200): nothing found but Herding's CPU scalar
    (``torch.as_tensor(radius)`` in a comparison, which the card's kernel reads at capture), and
    EpidemicContainment's host checks that the code itself skips under capture."""
    cls = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name]
    audit = audit_env_step(lambda: cls(neighbor_method="padded"), strict_scalars=False)
    assert not audit.findings, audit.report()
    assert [n.where.split(":")[0] for n in audit.notes] == (["envs/observations.py"] if name == "Herding" else [])


def test_a_reintroduced_host_copy_in_a_task_is_caught_at_its_line(monkeypatch):
    """Transport indexes with Physics.index's tensor; a Python list there (the code before) is a
    copy to the device, flagged at transport.py's line."""
    monkeypatch.setattr(Physics, "index", lambda self, bodies: list(bodies))
    audit = audit_env_step(VMAS_TASKS["VmasTransport"])
    assert any(f.where.startswith("envs/vmas_like/transport.py:") and f.why == COPY for f in audit.findings), \
        audit.report()


def test_a_reintroduced_sync_in_the_physics_is_caught(monkeypatch):
    original = Physics.step

    def step(self, s, force):
        if bool(force.abs().sum() > 0):  # a host read in the step
            pass
        return original(self, s, force)

    monkeypatch.setattr(Physics, "step", step)
    audit = audit_env_step(VMAS_TASKS["VmasWheel"])
    assert [f.op for f in audit.findings] == ["Tensor.__bool__"] and audit.findings[0].why == SYNC
    # the patch lives in tests/: the place is its caller's line, in VmasStep.constrain
    assert audit.findings[0].where.startswith("envs/vmas_like/task.py:") and audit.findings[0].where.endswith(
        " in constrain"), audit.report()


def test_the_cpu_only_exemptions_name_lines_that_exist():
    for path, function, line in CPU_ONLY:
        text = (ROOT / path).read_text()
        assert f"def {function}(" in text and text.count(line) == 1, (path, function, line)


def test_an_edited_cpu_only_guard_is_reported(monkeypatch):
    """Discovery's shortcut without its device-type guard would read the covered flags on the host
    on the card too: the line no longer matches its exemption, so the audit reports it."""
    import linecache

    path = str(ROOT / "envs/vmas_like/discovery.py")
    lines = linecache.getlines(path)
    monkeypatch.setitem(linecache.cache, path, (0, None, [ln.replace('covered.device.type == "cpu" and ', "")
                                                          for ln in lines], path))
    audit = audit_env_step(VMAS_TASKS["VmasDiscovery"], prepare=_cover_a_target)
    assert [(f.op, f.why) for f in audit.findings] == [("Tensor.__bool__", SYNC)], audit.report()
    assert audit.findings[0].where.startswith("envs/vmas_like/discovery.py:")


# ----------------------------------------------------------------------------- the audit's rules
def _found(body, setup=lambda: None) -> list[tuple[str, str]]:
    with CaptureAudit() as audit:
        made = setup()
        with audit.recording():
            body(made)
    return [(f.op, f.why) for f in audit.findings]


X = lambda: torch.arange(6.0)


@pytest.mark.parametrize("body, op, why", [
    (lambda x: x[0].item(), "Tensor.item", SYNC),
    (lambda x: bool(x[0] > 1), "Tensor.__bool__", SYNC),
    (lambda x: float(x.sum()), "Tensor.__float__", SYNC),
    (lambda x: range(6)[x.long()[1]], "Tensor.__index__", SYNC),
    (lambda x: x.tolist(), "Tensor.tolist", SYNC),
    (lambda x: x.cpu(), "Tensor.cpu", SYNC),
    (lambda x: x.numpy(), "Tensor.numpy", SYNC),
    (lambda x: x.nonzero(), "Tensor.nonzero", SHAPE),
    (lambda x: x[x > 2], "Tensor.__getitem__", SHAPE),
    (lambda x: torch.where(x > 2), "torch.where", SHAPE),
    (lambda x: torch.unique(x), "torch.unique", SHAPE),
    (lambda x: x.repeat_interleave(x.long()), "Tensor.repeat_interleave", SHAPE),
    (lambda x: torch.full((2,), x[0]), "torch.full", SYNC),
    (lambda x: torch.arange(x.long().max()), "aten._local_scalar_dense", SYNC),  # in C++: seen by the dispatch mode
    (lambda x: torch.tensor([1.0, 2.0], device=x.device), "torch.tensor", COPY),
    (lambda x: torch.as_tensor(0.5, device=x.device), "torch.as_tensor", COPY),
    (lambda x: x[[0, 2]], "Tensor.__getitem__", COPY),
    (lambda x: x[..., range(2)], "Tensor.__getitem__", COPY),
    (lambda x: x + torch.tensor(1.0), "Tensor.add", SCALAR),
    (lambda x: x + torch.tensor([1.0]), "Tensor.add", COPY),
    (lambda x: torch.nn.functional.one_hot(x.long()), "torch.one_hot", SYNC),
    (lambda x: x.index_select(0, torch.tensor([0, 1])), "Tensor.index_select", COPY),
    (lambda x: torch.tensor([1.0]).to(x.device), "Tensor.to", COPY),
    (lambda x: x.__setitem__(torch.arange(2), 1.0), "Tensor.__setitem__", COPY),
    (lambda x: torch.rand(3, generator=torch.Generator().manual_seed(0)), "torch.rand", GENERATOR),
    (lambda x: x.index_add(0, torch.arange(6, device=x.device) % 2, x), "aten.index_add", ORDER),
    (lambda x: x.scatter_add(0, torch.arange(6, device=x.device) % 2, x), "aten.scatter_add", ORDER),
    (lambda x: x.scatter_reduce(0, torch.arange(6, device=x.device) % 2, x, "sum"), "aten.scatter_reduce", ORDER),
])
def test_the_audit_flags_each_capture_illegal_op(body, op, why):
    assert _found(body, X) == [(op, why)]


@pytest.mark.parametrize("body", [
    lambda x: torch.zeros(3, device=x.device) + torch.full((3,), 2.0, device=x.device),
    lambda x: torch.arange(3, device=x.device).repeat_interleave(2),
    lambda x: torch.where(x > 2, x, 0.0) * 2.0,
    lambda x: x.clone().__setitem__(x > 2, 0.0),  # one bool mask, a number: masked_fill
    lambda x: (x[torch.arange(2)] + x[1:3], x[..., None][:, 0]),
    lambda x: torch.rand(3, device=x.device),  # the default generator: registered with the graph
    lambda x: torch.linspace(0, 1, 5, device=x.device).max(),
    lambda x: int(torch.tensor(3)) + torch.tensor([1, 2]).sum().item(),  # host data read on the host
    lambda x: torch.nn.functional.one_hot(x.long(), 6),  # its range checks run on the CPU only
    lambda x: None if x.is_cuda and torch.cuda.is_current_stream_capturing() else x.sum().item(),  # skipped there
    lambda x: x.long().index_add(0, torch.arange(6, device=x.device) % 2, x.long()),  # integer sums are exact
    lambda x: x.scatter_reduce(0, torch.arange(6, device=x.device) % 2, x, "amax"),  # a maximum has no order
    lambda x: x.index_put((torch.arange(6, device=x.device) % 2,), x, accumulate=True),  # sorted on CUDA
])
def test_the_audit_passes_what_a_capture_allows(body):
    assert _found(body, X) == []


def test_host_tensors_made_before_the_recording_are_known():
    """A constant made without a device at construction (outside the recording) is a CPU tensor
    mixed into the step."""
    assert _found(lambda made: made[0] * made[1], lambda: (X(), torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))) == [
        ("Tensor.mul", COPY)]
    assert _found(lambda made: made[0] * made[1], lambda: (X(), torch.tensor([1.0] * 6, device="cpu"))) == []
