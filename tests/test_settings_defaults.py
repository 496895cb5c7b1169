"""One home per default: the shipped controller settings live in the Rust core and Python reads
them through the bindings; one meaning of constraint_steps; every solver setting reachable from
a scenario's [controller] table."""

from __future__ import annotations

import json

import pytest

from thermorust import _core
from thermorust.config.controller import ControllerSettings
from thermorust.config.mpc import MpcSettings, SolverSettings, rust_default_settings
from thermorust.config.scenario import Scenario
from thermorust.control.mpc.linear import LinearMpc

# The shipped settings as the issue that fixed them states them (an independent statement, not
# a read-back of the code under test).
SHIPPED = {
    "np": 20,
    "nc": 1,
    "constraint_steps": "first_quarter_last",
    "alpha": 1.0,
    "beta": 1e-4,
    "u_min": 0.0,
    "u_max": 500.0,
    "t_over": 0.0,
    "fallback": "hold_previous",
}
SHIPPED_SOLVER = {"method": "active_set", "max_iter": 100, "tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-6}


def test_the_rust_defaults_are_the_shipped_settings() -> None:
    rust = rust_default_settings()
    assert {k: rust[k] for k in SHIPPED} == SHIPPED
    assert {k: rust["solver"][k] for k in SHIPPED_SOLVER} == SHIPPED_SOLVER


def test_python_reads_the_rust_defaults_instead_of_copying_them() -> None:
    rust = rust_default_settings()
    assert MpcSettings().to_dict() == rust
    assert ControllerSettings().mpc_settings() == rust
    # and the core built from Python's defaults holds exactly Rust's defaults
    assert json.loads(_core.MpcController(json.dumps(MpcSettings().to_dict())).settings_json()) == rust


def _first_quarter_last(np_: int) -> list[int]:
    # Python's round() is round-half-to-even, which is the documented rule
    return sorted({1, max(1, round(np_ / 4)), np_})


@pytest.mark.parametrize("np_", [1, 2, 3, 6, 10, 14, 20, 30, 50])
def test_constraint_steps_have_one_meaning(np_: int) -> None:
    for nc in sorted({1, min(np_, 3)}):
        rule = ControllerSettings(np=np_, nc=nc)
        assert list(rule.output_constraint_steps()) == _first_quarter_last(np_)
        assert list(ControllerSettings(np=np_, nc=nc, constraint_steps="all").output_constraint_steps()) == list(
            range(1, np_ + 1)
        )
        assert MpcSettings(np=np_, nc=nc).resolved_constraint_steps() == _first_quarter_last(np_)


def test_the_criterion_bench_case_is_a_named_configuration() -> None:
    bench = MpcSettings.criterion_bench()
    assert (bench.np, bench.nc, bench.constraint_steps) == (30, 3, "all")
    assert json.loads(_core.mpc_criterion_settings())["np"] == 30


def test_every_solver_setting_is_reachable_from_a_scenario() -> None:
    every = {
        "method": "clarabel",
        "clarabel_on_failure": False,
        "active_set_max_iter": 77,
        "active_set_tol_feas": 1e-8,
        "active_set_warm_start": False,
        "max_iter": 55,
        "time_limit_s": 2.5,
        "tol_gap_abs": 1e-7,
        "tol_gap_rel": 2e-7,
        "tol_feas": 3e-7,
        "accept_almost_solved": True,
        "equilibrate": False,
        "iterative_refinement": True,
        "verbose": False,
        "direct_solve_method": "qdldl",
        "static_regularization_constant": 2e-8,
        "max_threads": 1,
        "condense_threads": 2,
    }
    assert sorted(every) == sorted(f for f in SolverSettings.__dataclass_fields__)  # the list above is complete
    scenario = Scenario(name="s", reference_c=(100.0,), controller={"solver": every})
    settings = ControllerSettings.from_dict(scenario.controller)
    core = _core.MpcController(json.dumps(settings.mpc_settings()))
    assert json.loads(core.settings_json())["solver"] == every
    LinearMpc(settings.mpc_settings())  # the Python front accepts the same table
    # a partial override keeps the other solver settings
    partial = settings.with_overrides({"solver": {"max_iter": 9}})
    assert partial.solver.max_iter == 9 and partial.solver.active_set_max_iter == 77
