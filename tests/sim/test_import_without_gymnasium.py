"""The gateway's image has no Gymnasium: the numpy-only simulator modules must import
without it (GET /runs/{id}/scene uses uavris_sim.scene_layout), and the Env names say
what is missing."""

import subprocess
import sys

CODE = """
import sys
sys.modules["gymnasium"] = None  # as if not installed: any import of it fails
from uavris_common.config import load_scenario
from uavris_sim.scene_layout import static_scene
scene = static_scene(load_scenario("paper-default"))
print(len(scene["entities"][0]["cubes"]))
import uavris_sim
try:
    uavris_sim.make_env
except ImportError as exc:
    print("ImportError:", exc)
"""


def test_scene_layout_without_gymnasium():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert int(lines[0]) > 0
    assert lines[1].startswith("ImportError: uavris_sim.make_env needs Gymnasium")
