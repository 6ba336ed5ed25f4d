"""docking_trial's image -> PWM latency (image_to_pwm_latencies), its percentiles, and how a trial's
plant variation travels to sim.launch (variation_arg, condition_args)."""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "src"))

from usv_docking.nodes.trial import condition_args, image_to_pwm_latencies, percentile, variation_arg  # noqa: E402
from usv_docking.sim.variation import PlantVariation, draw_variation  # noqa: E402

pytestmark = pytest.mark.py38


def test_latency_runs_from_the_image_through_the_next_goal_to_the_next_auto_pwm():
    cycles = [(1.0, True), (1.1, True), (1.2, True)]
    commands = [(t, True) for t in (0.98, 1.02, 1.06, 1.10, 1.12, 1.14, 1.22)]
    # Image at 1.00, published at 1.03: the cycle at 1.10, then the command at 1.12.
    assert image_to_pwm_latencies([(1.00, 1.03)], cycles, commands) == [pytest.approx(0.12)]
    # Published in the tick of a cycle: that cycle may have run first, so the next one counts (1.20 -> 1.22).
    assert image_to_pwm_latencies([(1.05, 1.10)], cycles, commands) == [pytest.approx(0.17)]
    # A command in the goal's own tick is not taken either (1.10 -> 1.12).
    assert image_to_pwm_latencies([(0.95, 1.0)], cycles, commands) == [pytest.approx(0.17)]
    # Order of the inputs does not matter.
    assert image_to_pwm_latencies([(1.00, 1.03)], cycles[::-1], commands[::-1]) == [pytest.approx(0.12)]


def test_estimates_without_a_goal_or_an_auto_pwm_after_them_have_no_latency():
    commands = [(0.9, True), (1.12, True), (1.22, False)]
    # The next cycle sent no goal (SEARCH, DOCKED): no sample, even though a later cycle does.
    assert image_to_pwm_latencies([(1.0, 1.03)], [(0.9, True), (1.1, False), (1.2, True)], commands) == []
    # The next command after the goal is not AUTO (STOP, MANUAL): no sample.
    assert image_to_pwm_latencies([(1.1, 1.15)], [(0.9, True), (1.2, True)], commands) == []
    # Too late in the trial for a cycle, or for a command after it.
    assert image_to_pwm_latencies([(1.3, 1.31)], [(0.9, True), (1.2, True)], commands) == []
    assert image_to_pwm_latencies([(1.2, 1.21)], [(0.9, True), (1.25, True)], commands) == []
    assert image_to_pwm_latencies([], [(0.9, True), (1.2, True)], commands) == []
    # Published before the first command was heard (the trial's subscriber joined late): not measured,
    # since its "next" command would only be the first one heard.
    cycles = [(1.0, True), (1.1, True), (1.2, True)]
    assert image_to_pwm_latencies([(0.98, 1.0), (1.05, 1.08), (1.15, 1.16)], cycles,
                                  [(1.09, True), (1.22, True)]) == [pytest.approx(0.07)]
    assert image_to_pwm_latencies([(1.0, 1.01)], [], commands) == []
    # With header.seq: a command or cycle after a gap in the recording (lost messages) answers nothing,
    # while the same stamps without a gap do.
    est = [(1.00, 1.03)]
    whole = [(0.98, True, 7), (1.02, True, 8), (1.12, True, 9)]
    assert image_to_pwm_latencies(est, cycles, whole) == [pytest.approx(0.12)]
    assert image_to_pwm_latencies(est, cycles, [(0.98, True, 7), (1.02, True, 8), (1.12, True, 12)]) == []
    assert image_to_pwm_latencies(est, [(1.0, True, 3), (1.1, True, 5)], whole) == []
    assert image_to_pwm_latencies(est, [(1.0, True, 3), (1.1, True, 4)], whole) == [pytest.approx(0.12)]
    assert image_to_pwm_latencies([(1.0, 1.01)], cycles, []) == []


def test_latency_of_a_simulated_pipeline_spans_one_goal_and_one_control_period():
    # Estimates at 10 Hz with 30 ms of processing, pbvs at 10 Hz, the controller at 50 Hz, each at its own
    # phase: every latency lies between the processing time and processing + both periods.
    rng = np.random.RandomState(4)
    images = np.sort(rng.uniform(0.0, 60.0, 600))
    est = [(t, t + 0.030) for t in images]
    cycles = [(0.037 + 0.1 * k, True) for k in range(620)]
    commands = [(0.011 + 0.02 * k, True) for k in range(3100)]
    lat = image_to_pwm_latencies(est, cycles, commands)
    assert len(lat) == len(est)
    assert min(lat) > 0.030 and max(lat) <= 0.030 + 0.1 + 0.02 + 1e-9
    # Uniform arrival phases: the median wait is about half a goal period and half a control period.
    assert 0.030 + 0.04 < percentile(lat, 50) < 0.030 + 0.08
    assert percentile(lat, 99) > 0.030 + 0.09


def test_percentile_matches_numpy_and_is_none_when_empty():
    xs = list(np.random.RandomState(1).exponential(40.0, 101))
    for q in (0, 50, 99, 100):
        assert percentile(xs, q) == pytest.approx(float(np.percentile(xs, q)))
    assert percentile([], 50) is None


def test_a_drawn_variation_reaches_sim_launch_as_yaml_it_reads_back():
    v = draw_variation(np.random.RandomState(7)).as_dict()
    back = yaml.safe_load(variation_arg(v))  # what roslaunch's rosparam does with the arg
    assert set(back) == set(v)
    assert all(isinstance(x, float) and math.isclose(x, v[k], abs_tol=1e-9) for k, x in back.items())
    assert PlantVariation(**back) == PlantVariation(**{k: round(x, 10) for k, x in v.items()})
    # None fields (the boat's own value) are left out; a tiny value stays a number.
    back = yaml.safe_load(variation_arg({"mass_scale": 1.2, "thrust_expo": 1e-5, "reverse_ratio": None}))
    assert back == {"mass_scale": 1.2, "thrust_expo": pytest.approx(1e-5)}
    assert variation_arg(None) == variation_arg({}) == "{}"


def test_condition_args_are_sim_launch_args_and_empty_for_the_defaults():
    assert condition_args() == []
    args = dict(a.split(":=", 1) for a in condition_args(2.5, [0.2, -1.0], {"mass_scale": 0.8}))
    assert float(args["wind_speed"]) == 2.5
    assert float(args["current_speed"]) == 0.2 and float(args["current_direction"]) == -1.0
    assert yaml.safe_load(args["variation"]) == {"mass_scale": 0.8}
