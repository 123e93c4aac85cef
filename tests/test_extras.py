"""The light install (`pip install -e .`): jaxnav, a rollout and the main job's learner run in a
process where no extra's module can be imported, and a module that needs an extra says in one line
which one to install."""

import json
import subprocess
import sys

import pytest

from jaxnav import extras

# Every module an extra provides, made unimportable in the child process by a meta-path finder.
BLOCKER = f"""
import sys

class Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {sorted(extras.EXTRAS)!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

sys.meta_path.insert(0, Blocked())
"""


def _run(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args] if args else [sys.executable, "-c", BLOCKER + code],
                          capture_output=True, text=True, timeout=600)


def test_the_blocker_blocks():
    out = _run("import torch")
    assert out.returncode != 0 and "No module named 'torch'" in out.stderr


def test_the_world_a_rollout_and_the_learner_run_without_any_extra(tmp_path):
    out = _run(f"""
import json, sys
import jax, jaxnav
from jaxnav.policies import follower
from train import ddpg
from train.config import DDPGConfig

env = jaxnav.make_env("paper")
traj = jaxnav.rollout(env, follower, jax.random.key(0), num_envs=4, num_steps=20)
config = DDPGConfig(out={str(tmp_path / "run")!r}, scenario="paper", final_scenario="", init_actor="random",
                    num_envs=16, shards=2, steps_per_call=10, updates_per_step=2, batch_size=16, buffer_size=2000,
                    learning_starts=64, total_env_steps=480, critic_warmup=5, eval_episodes=4, eval_every=320,
                    checkpoint_every=160, final_episodes=0, tensorboard=False, crowd=0, final_crowds=(0,),
                    track=False, sectors=0)
ddpg.train(config, log=lambda line: None)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in {sorted(extras.EXTRAS)!r})
print(json.dumps({{"obs": list(traj.obs.shape), "loaded": loaded}}))
""")
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"obs": [20, 4, 6], "loaded": []}
    assert (tmp_path / "run" / "actor").is_dir()


def test_the_noise_models_fitting_needs_no_extra():
    """The fits from records (jaxnav.noise) and distill's --refit import without torch or OpenCV."""
    out = _run(f"""
import json, sys
import detector.distill, jaxnav.noise.crowd_fit, jaxnav.noise.fit
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {sorted(extras.EXTRAS)!r})))
""")
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("command, module, package, extra", [
    ("detector.train", "detector.train", "opencv-python-headless", "detector"),  # cv2 is imported before torch
    ("detector.bench", "detector.bench", "torch", "detector"),
    ("jaxnav.gym", "jaxnav.gym", "gymnasium", "interop"),
    ("eval", "eval.plots", "opencv-python-headless", "detector"),  # the first module of python -m eval that needs it
])
def test_a_command_that_needs_a_missing_extra_says_which_in_one_line(command, module, package, extra):
    out = _run(f"import runpy, sys\nsys.argv = [{command!r}, '--help']\nrunpy.run_module({command!r}, run_name='__main__', "
               "alter_sys=True)")
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [f'{module} needs {package}, which is not installed: '
                                               f'pip install -e ".[{extra}]"']


def test_an_import_error_that_no_extra_provides_stays_itself():
    error = ModuleNotFoundError("No module named 'nothing_here'", name="nothing_here")
    assert extras.missing(error, "m") is error
    with pytest.raises(SystemExit, match=r'm needs dv-processing, which is not installed: pip install -e "\.\[recordings\]"'):
        raise extras.missing(ModuleNotFoundError("x", name="dv_processing"), "m")
