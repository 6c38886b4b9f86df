"""Constraint specs: JSON round trip, clear errors, and the shape of each log-likelihood."""

from __future__ import annotations

import json

import pytest
import torch

from gsc.diffusion.constraints import Constraint, InsideRegion, KeepAway, Pin, SpreadPlacements, compile_constraints

SPECS = [
    SpreadPlacements(),
    SpreadPlacements(steps=(1, 3), margin=0.1, weight=2.0),
    InsideRegion(node=-1, obj="box", low=(0.0, 0.0), high=(1.0, 1.0)),
    InsideRegion(node=2, obj="box", low=(0.0, 0.0, 0.0), high=(1.0, 1.0, 0.5), softness=0.02),
    KeepAway(node=1, obj="box", min_distance=0.1, low=(0.0, 0.0), high=(0.2, 0.2)),
    KeepAway(node=-1, obj="box", min_distance=0.1, other="hook", dims=3),
    Pin(node=0, obj="hook", value=(0.3, 0.4), scale=0.05),
]


class TableView:
    """Two objects, box (xyz) and hook (xyz), at two state nodes; place steps 1 and 3."""

    num_nodes = 2

    def __init__(self, x0: torch.Tensor):  # (N, 16): node0 box, node0 hook, node1 box, node1 hook, place xy 1, place xy 3
        self.x0 = x0

    def position(self, node: int, obj: str) -> torch.Tensor:
        k = node % self.num_nodes
        j = {"box": 0, "hook": 1}[obj]
        return self.x0[:, 6 * k + 3 * j : 6 * k + 3 * j + 3]

    def place_steps(self) -> list[int]:
        return [1, 3]

    def placement(self, step: int) -> torch.Tensor:
        start = 12 + 2 * [1, 3].index(step)
        return self.x0[:, start : start + 2]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.kind)
def test_json_round_trip(spec):
    data = json.loads(json.dumps(spec.to_json()))
    assert data["kind"] == spec.kind
    assert Constraint.from_json(data) == spec
    assert type(spec).from_json(data) == spec


@pytest.mark.parametrize(
    "data, field",
    [
        ({"kind": "stay_put"}, "kind"),
        ({"obj": "box"}, "kind"),
        ({"kind": "inside_region", "obj": "box", "low": [0, 0], "high": [1, 1]}, "node"),
        ({"kind": "inside_region", "node": "last", "obj": "box", "low": [0, 0], "high": [1, 1]}, "node"),
        ({"kind": "inside_region", "node": 1, "obj": "box", "low": [0, 0], "high": [1]}, "high"),
        ({"kind": "inside_region", "node": 1, "obj": "box", "low": [0, 2], "high": [1, 1]}, "high"),
        ({"kind": "inside_region", "node": 1, "obj": "box", "low": [0], "high": [1]}, "low"),
        ({"kind": "inside_region", "node": 1, "obj": "box", "low": [0, 0], "high": [1, 1], "weight": -1}, "weight"),
        ({"kind": "keep_away", "node": 1, "obj": "box", "min_distance": 0.1}, "other"),
        ({"kind": "keep_away", "node": 1, "obj": "box", "min_distance": 0.1, "other": "hook", "low": [0, 0]}, "other"),
        ({"kind": "keep_away", "node": 1, "obj": "box", "min_distance": 0.0, "other": "hook"}, "min_distance"),
        ({"kind": "pin", "node": 0, "obj": "box", "value": [0, "x"]}, "value"),
        ({"kind": "pin", "node": 0, "obj": "box", "value": [0, 0], "sclae": 1.0}, "sclae"),
        ({"kind": "spread_placements", "steps": [1, 1]}, "steps"),
        ({"kind": "spread_placements", "weight": True}, "weight"),
    ],
)
def test_a_malformed_spec_names_the_field(data, field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        Constraint.from_json(data)


def test_from_json_of_a_subclass_refuses_another_kind():
    with pytest.raises(ValueError, match="'kind'"):
        Pin.from_json(SPECS[2].to_json())


def _x0(n: int = 1, **at: list[float]) -> torch.Tensor:
    x = torch.zeros(n, 16)
    slots = {"box0": 0, "hook0": 3, "box1": 6, "hook1": 9, "place1": 12, "place3": 14}
    for name, value in at.items():
        x[:, slots[name] : slots[name] + len(value)] = torch.tensor(value)
    return x


def _value_and_grad(spec: Constraint, x0: torch.Tensor) -> tuple[float, torch.Tensor]:
    x0 = x0.clone().requires_grad_(True)
    log_h = compile_constraints([spec], TableView)(x0)
    (grad,) = torch.autograd.grad(log_h.sum(), x0)
    return float(log_h.sum().detach()), grad


def test_inside_region_is_flat_inside_and_pulls_in_from_outside():
    spec = InsideRegion(node=-1, obj="box", low=(0.0, 0.0), high=(1.0, 1.0))
    inside, g_in = _value_and_grad(spec, _x0(box1=[0.5, 0.5, 0.0]))
    outside, g_out = _value_and_grad(spec, _x0(box1=[1.5, 0.5, 0.0]))
    assert abs(inside) < 1e-6 and g_in.abs().max() < 1e-6
    assert outside == pytest.approx(-0.5, abs=0.01)  # linear in the violation
    assert g_out[0, 6] < -0.9 and g_out[0, 7:].abs().max() < 1e-6  # pulls x back, nothing else moves


def test_keep_away_from_a_box_pushes_out_even_from_inside():
    spec = KeepAway(node=1, obj="box", min_distance=0.1, low=(0.0, 0.0), high=(1.0, 1.0))
    far, _ = _value_and_grad(spec, _x0(box1=[1.5, 0.5, 0.0]))
    inside, g = _value_and_grad(spec, _x0(box1=[0.9, 0.5, 0.0]))
    assert abs(far) < 1e-6
    assert inside == pytest.approx(-0.2, abs=0.01)  # 0.1 inside + 0.1 margin
    assert g[0, 6] > 0.9  # out through the nearest face (x = 1)


def test_keep_away_from_another_object_pushes_them_apart():
    spec = KeepAway(node=-1, obj="box", min_distance=0.5, other="hook")
    value, g = _value_and_grad(spec, _x0(box1=[0.0, 0.0, 0.0], hook1=[0.2, 0.0, 0.0]))
    assert value == pytest.approx(-0.3, abs=0.01)
    assert g[0, 6] < 0 and g[0, 9] > 0


def test_pin_is_a_quadratic_well():
    spec = Pin(node=0, obj="hook", value=(0.3, 0.4), scale=0.1)
    at, _ = _value_and_grad(spec, _x0(hook0=[0.3, 0.4, 0.0]))
    off, g = _value_and_grad(spec, _x0(hook0=[0.4, 0.4, 0.0]))
    assert at == 0.0 and off == pytest.approx(-0.5, rel=1e-4)
    assert g[0, 3] < 0 and g[0, 4] == 0


def test_spread_placements_rewards_distance_and_the_margin_stops_it():
    spread = SpreadPlacements()
    near, g = _value_and_grad(spread, _x0(place1=[0.0, 0.0], place3=[0.1, 0.0]))
    far, _ = _value_and_grad(spread, _x0(place1=[0.0, 0.0], place3=[0.5, 0.0]))
    assert far > near and g[0, 12] < 0 and g[0, 14] > 0
    hinge = SpreadPlacements(margin=0.2)
    assert _value_and_grad(hinge, _x0(place1=[0.0, 0.0], place3=[0.5, 0.0]))[0] > -1e-6
    assert _value_and_grad(hinge, _x0(place1=[0.0, 0.0], place3=[0.1, 0.0]))[0] < -0.09
    with pytest.raises(ValueError, match="'steps'"):
        compile_constraints([SpreadPlacements(steps=(1, 2))], TableView)(_x0())


def test_compile_sums_specs_and_accepts_json_dicts():
    specs = [SPECS[2], SPECS[6].to_json()]
    x0 = _x0(n=3, box1=[1.5, 0.5, 0.0], hook0=[0.35, 0.4, 0.0])
    total = compile_constraints(specs, TableView)(x0)
    parts = [compile_constraints([s], TableView)(x0) for s in specs]
    assert total.shape == (3,)
    torch.testing.assert_close(total, parts[0] + parts[1])
