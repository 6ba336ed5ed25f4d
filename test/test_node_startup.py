"""Nodes refuse bad configuration with one clear message and a non-zero exit (no crash loop)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(__file__))
from rosmaster import rosmaster  # noqa: E402

CASES = [
    ("remembered_dock_node", ["_dock_source:=gps"], "dock source must be one of"),
    ("remembered_dock_node", ["_dock_source:=param", "_dock_pose:=[1.0, 2.0]"], "~dock_pose must be [x, y, yaw]"),
    ("remembered_dock_node", ["_rate:=-3"], "~rate must be >= 0"),
    ("data_logger_node", ["_slop:=-0.01"], "~slop must be in (0, 1] s"),
    ("data_logger_node", ["_dock_source:=param"], "~dock_source param needs ~dock_pose"),
    ("data_logger_node", ["_filters:={max_distanse: 3.0}"], "unknown labeler parameter(s): max_distanse"),
    ("data_logger_node", ["_filters:={min_yaw: -1.0}"], "min_yaw must be >= 0"),
    ("data_logger_node", ["_sync_queue_size:=0"], "~sync_queue_size must be an integer >= 1"),
    ("data_logger_node", ["_output_dir:=/proc/no_such_dir/data"], "cannot be created"),
    ("ndpe_node", [], "missing required parameter ~model"),
    ("ndpe_node", ["_model:=/no/such/model.pt"], "cannot use model /no/such/model.pt"),
    ("ndpe_node", ["_model:=" + os.path.join(ROOT, "README.md")], "cannot use model"),
    ("controller_node", ["_rate_hz:=0"], "rate_hz"),
    ("sim_node", ["_realtime_factor:=-1"], "~realtime_factor must be >= 0"),
    ("sim_node", ["_boat_config:=/no/such/boat.yaml"], "boat.yaml"),
    ("sim_node", ["_camera_rate:=0"], "~camera_rate must be > 0 Hz"),
    ("sim_node", ["_camera_replay:=-2"], "~camera_replay must be >= 0 frames"),
    ("sim_node", ["_current_speed:=nan"], "~current_speed and ~current_direction must be finite"),
    ("sim_node", ["_current_speed:=0.2", "_current_direction:=inf"], "~current_speed and ~current_direction must"),
    ("sim_node", ["_plant_variation:={mass_scal: 1.2}"], "~plant_variation: unknown field(s) mass_scal"),
    ("sim_node", ["_plant_variation:={thrust_expo: 1.5}"], "~plant_variation: plant variation.thrust_expo"),
    ("sim_node", ["_plant_variation:=[1.2, 0.5]"], "~plant_variation must be a mapping of mass_scale"),
    ("sim_node", ["_plant_variation:={mass_scale: 1000.0}"], "~plant_variation: plant variation"),
    ("pbvs_node", ["_filter:={chi2_threshld: 3.0}"], "chi2_threshld"),
]


@pytest.fixture(scope="module")
def master_env():
    with rosmaster() as env:
        yield env


@pytest.mark.parametrize("node,args,message", CASES, ids=[c[2] for c in CASES])
def test_bad_configuration_exits_nonzero_with_message(master_env, node, args, message):
    name = "bad_config_%d" % CASES.index((node, args, message))  # fresh private params per case
    r = subprocess.run(["rosrun", "usv_docking", node, "__name:=" + name] + args, env=master_env, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, timeout=60)
    assert r.returncode == 1, r.stdout
    assert message in r.stdout, r.stdout
