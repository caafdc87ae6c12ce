import numpy as np
import pytest
from tracepolicy.envs.libero import EPISODE_LIMITS, SUITES, get_task, n_tasks
from tracepolicy.envs.libero.render import is_gl_error, retry_gl


def test_task_spec():
    spec = get_task("libero_goal", 8)
    assert spec.name == "put_the_bowl_on_the_plate"
    assert spec.language == "put the bowl on the plate"
    assert spec.bddl_path.endswith("put_the_bowl_on_the_plate.bddl")
    assert spec.init_states.shape[0] == 50 and spec.init_states.ndim == 2
    assert EPISODE_LIMITS == {
        "libero_spatial": 220,
        "libero_object": 280,
        "libero_goal": 300,
        "libero_10": 520,
        "libero_90": 400,
    }
    assert {s: n_tasks(s) for s in SUITES} == {s: (90 if s == "libero_90" else 10) for s in SUITES}


def test_unknown_suite_and_task_are_named():
    with pytest.raises(ValueError, match="'libero_gaol'.*libero_goal"):
        get_task("libero_gaol", 0)
    with pytest.raises(ValueError, match=r"10.*libero_goal.*\[0, 10\)"):
        get_task("libero_goal", 10)
    with pytest.raises(ValueError, match="task id"):
        get_task("libero_goal", np.float64(1.0))


def test_gl_errors_are_retried_then_reported():
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise RuntimeError("Failed to initialize EGL display")
        return "renderer"

    assert retry_gl(flaky, "a renderer", attempts=3, delay_s=0) == "renderer"
    assert len(calls) == 3

    def broken():
        raise RuntimeError("eglMakeCurrent failed: framebuffer incomplete")

    with pytest.raises(
        RuntimeError, match="could not create a renderer after 2 attempts.*MUJOCO_GL"
    ):
        retry_gl(broken, "a renderer", attempts=2, delay_s=0)

    def bad_argument():
        calls.append(1)
        raise ValueError("width must be positive")

    calls.clear()
    with pytest.raises(ValueError, match="width"):
        retry_gl(bad_argument, "a renderer", attempts=3, delay_s=0)
    assert len(calls) == 1  # not a GL error: no retry
    assert is_gl_error(RuntimeError("EGL_BAD_ALLOC"))
    assert not is_gl_error(KeyError("agentview"))


def test_robosuite_starts_without_its_two_known_notices_and_keeps_others():
    import subprocess
    import sys

    code = (
        "from tracepolicy.envs.libero import LiberoEnv\n"
        "from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER as log\n"
        "log.warning('another robosuite warning')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    text = out.stdout + out.stderr
    assert "private macro file" not in text and "make sure gym is installed" not in text
    assert "another robosuite warning" in text


def test_the_suite_constants_and_the_eval_layer_import_without_mujoco():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from tracepolicy.envs.libero import EPISODE_LIMITS, SUITES, get_task\n"
        "import tracepolicy.eval.harness, tracepolicy.eval.cli, tracepolicy.eval.compare\n"
        "from tracepolicy.data.experts import GENERATOR_VERSION\n"
        "import tracepolicy.data.generate as gen\n"
        "assert gen.GENERATOR_VERSION is GENERATOR_VERSION\n"
        "assert EPISODE_LIMITS['libero_goal'] == 300 and 'libero_10' in SUITES\n"
        "assert get_task('libero_goal', 8).init_states.shape[0] == 50\n"
        "print('loaded:', sorted(m for m in ('mujoco', 'robosuite') if m in sys.modules))\n"
        "from tracepolicy.envs.libero import LiberoEnv\n"
        "print('loaded:', 'mujoco' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = [ln for ln in out.stdout.splitlines() if ln.startswith("loaded:")]
    assert loaded == ["loaded: []", "loaded: True"]
