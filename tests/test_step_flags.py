"""The one reduction of step reports: ``combine`` (a block of steps) and ``FlagTotals`` (the same
in place, what CUDA graphs use) agree, and ``Runner.fix`` reads them."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.step_flags import FlagTotals, StepInfo, combine

pytestmark = pytest.mark.fast


def _info(overflow, needed, nonfinite, radius, report):
    return StepInfo(reports={"r": torch.tensor([report, 2 * report])},
                    overflow=None if overflow is None else torch.tensor(overflow),
                    needed=None if needed is None else torch.tensor(needed),
                    nonfinite=torch.tensor(nonfinite),
                    radius=None if radius is None else torch.tensor(radius))


INFOS = [_info(False, [3, 4], False, 0.1, 1.0), _info(True, [7, 2], False, 0.3, 2.0), _info(False, [5, 9], True, 0.2, 0.5)]


def test_combine_takes_any_flag_the_largest_need_and_sums_reports():
    total = combine(INFOS)
    assert bool(total.overflow) and bool(total.nonfinite)
    assert total.needed.tolist() == [7, 9]
    assert float(total.radius) == pytest.approx(0.3)
    assert total.reports["r"].tolist() == [3.5, 7.0]
    assert combine([]) is None
    quiet = combine([_info(None, None, False, None, 1.0)])
    assert quiet.overflow is None and quiet.needed is None and quiet.radius is None and not bool(quiet.nonfinite)


def test_flag_totals_in_place_equal_combine_and_clear():
    totals = FlagTotals(torch.device("cpu"), torch.float32)
    for info in INFOS:
        totals.add(info)
    got, want = totals.info(), combine(INFOS)
    assert bool(got.overflow) == bool(want.overflow) and bool(got.nonfinite) == bool(want.nonfinite)
    assert got.needed.tolist() == want.needed.tolist()
    assert float(got.radius) == pytest.approx(float(want.radius))
    assert got.reports["r"].tolist() == want.reports["r"].tolist()
    totals.add(INFOS[0])
    assert got.needed.tolist() == [7, 9], "info() returns copies"
    totals.clear()
    cleared = totals.info()
    assert not bool(cleared.overflow) and not bool(cleared.nonfinite) and cleared.needed.tolist() == [0, 0]
    assert cleared.reports["r"].tolist() == [0.0, 0.0]
    no_reports = FlagTotals(torch.device("cpu"), torch.float32, reports=False)
    no_reports.add(INFOS[1])
    assert no_reports.info().reports == {} and no_reports.info().overflow is not None


def test_fix_grows_the_capacity_and_asks_for_a_redo():
    sim = rt.Simulation(200, [R.Separate(radius=0.1)], dim=2, max_neighbors=None, neighbor_method="padded", seed=1)
    sim.step()
    capacity = sim.search.capacity
    info = StepInfo(reports={}, overflow=torch.tensor(True),
                    needed=torch.tensor([capacity.neighbors + 5, capacity.cell + 3]), nonfinite=torch.tensor(False))
    assert sim.fix(info) == "capacity"
    grown = sim.search.capacity
    assert grown.neighbors >= capacity.neighbors + 5 and grown.cell >= capacity.cell + 3
    assert sim.fix(StepInfo(reports={}, overflow=torch.tensor(False), needed=torch.tensor([0, 0]),
                            nonfinite=torch.tensor(True))) is None  # non-finite values are each caller's policy
    assert sim.fix(None) is None
    within = StepInfo(reports={}, overflow=None, needed=None, nonfinite=torch.tensor(False),
                      radius=torch.tensor(0.05))
    assert sim.fix(within) is None
    radius = torch.tensor([0.1])
    grown_in_place = rt.Simulation(200, [R.Separate(radius=radius)], dim=2, neighbor_method="padded", seed=1)
    radius.fill_(0.2)  # a [B] radius grown in place: the step reports it, fix covers it
    _, report = grown_in_place.program(grown_in_place.state, grown_in_place.inputs)
    assert grown_in_place.fix(report) == "radius" and grown_in_place.search.radius >= 0.2
