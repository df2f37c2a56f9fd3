"""The optional extras: with one missing, the command that needs it names the extra and exits 2 (no
traceback); the accelerated modules run without theirs (numba, fastcrc) with the same results.

An extra is made missing at the import seam: a child interpreter starts with ``sys.modules[name] =
None`` for the extra's modules, so every ``import name`` in it raises ImportError, exactly as in an
install without the extra. Real CLI, real plant, real codecs.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from atdm_sitl.errors import MissingExtraError, UsageError
from atdm_sitl.extras import EXTRA_OF_MODULE, missing_extra, require_extra
from atdm_sitl.mavlink.crc import mcrf4xx as python_mcrf4xx


def _child(code: str, hidden: tuple[str, ...], timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in which the modules ``hidden`` cannot be imported."""
    prelude = f"import sys\nfor _name in {hidden!r}:\n    sys.modules[_name] = None\n"
    return subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout_s
    )


def _cli(args: list[str], hidden: tuple[str, ...], tmp_path) -> subprocess.CompletedProcess:
    code = f"""
        import os, sys
        os.chdir({str(tmp_path)!r})
        from atdm_sitl.cli import main
        sys.argv = ["atdm-sitl", *{args!r}]
        main()
    """
    return _child(code, hidden)


@pytest.mark.parametrize(
    ("args", "hidden", "extra", "needed_for"),
    [
        (["review", "x.rrd"], ("rerun", "rerun_cli"), "record", "atdm-sitl review"),
        (["can", "serve", "--duration", "1"], ("can", "isotp", "dynamixel_sdk"), "can", "atdm-sitl can"),
        (["run", "--duration", "1", "--can"], ("can", "isotp", "dynamixel_sdk"), "can", "atdm-sitl run --can"),
        (["run", "--duration", "1", "--record", "a.rrd"], ("rerun", "rerun_cli"), "record", "recording a flight"),
        (["demo"], ("mavsdk",), "missions", "atdm-sitl demo"),
        (["workspace", "--case", "hover", "-o", "ws"], ("matplotlib",), "plots", "atdm-sitl workspace"),
    ],
)
def test_a_command_without_its_extra_names_it_and_exits_2(tmp_path, args, hidden, extra, needed_for):
    result = _cli(args, hidden, tmp_path)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert f"{needed_for}" in result.stderr
    assert f"needs the '{extra}' extra" in result.stderr
    assert f"pip install 'atdm-sitl[{extra}]'" in result.stderr
    assert list(tmp_path.iterdir()) == [], "the command failed before it wrote anything"


def test_the_core_commands_run_without_any_extra(tmp_path):
    every_extra = tuple(EXTRA_OF_MODULE)
    result = _cli(["kinematics", "fk", "0", "0", "0", "0", "--json"], every_extra, tmp_path)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["position_m"] == pytest.approx([0.77, 0.001, 0.0], abs=1e-9)


def test_require_extra_raises_a_usage_error_only_for_a_missing_module():
    require_extra("fast", "numpy", "anything")  # installed: no error
    with pytest.raises(MissingExtraError) as err:
        require_extra("record", "atdm_sitl_no_such_module", "atdm-sitl review")
    assert isinstance(err.value, UsageError) and err.value.extra == "record"
    assert str(err.value).startswith("atdm-sitl review needs the 'record' extra")


def test_only_the_extras_own_modules_count_as_a_missing_extra():
    assert missing_extra(ModuleNotFoundError("x", name="rerun.blueprint"), "atdm-sitl run").extra == "record"
    assert missing_extra(ModuleNotFoundError("x", name="isotp"), "atdm-sitl run").extra == "can"
    assert missing_extra(ModuleNotFoundError("x", name="mujoco"), "atdm-sitl run") is None
    assert missing_extra(ImportError("cannot import name 'x'"), "atdm-sitl run") is None


def test_the_pure_python_crc_equals_the_compiled_one():
    fastcrc = pytest.importorskip("fastcrc.crc16")
    rng = np.random.default_rng(4)
    for n in (0, 1, 9, 280):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert python_mcrf4xx(data) == fastcrc.mcrf4xx(data)
        assert python_mcrf4xx(memoryview(data)[1:], 0x1D2C) == fastcrc.mcrf4xx(memoryview(data)[1:], 0x1D2C)


def test_mavlink_frames_are_the_same_bytes_without_fastcrc():
    code = """
        from atdm_sitl.mavlink import codec
        from atdm_sitl.mavlink.codec import MavCodec, mavlink
        assert codec.mcrf4xx.__module__ == "atdm_sitl.mavlink.crc", codec.mcrf4xx.__module__
        c = MavCodec(1, 200)
        frame = c.encode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
        assert [m.get_type() for m in MavCodec(1, 1).decode(frame)] == ["HEARTBEAT"]
        print(frame.hex())
    """
    result = _child(code, ("fastcrc",))
    assert result.returncode == 0, result.stderr
    from atdm_sitl.mavlink.codec import MavCodec, mavlink

    expected = MavCodec(1, 200).encode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    assert result.stdout.strip() == expected.hex()


_HOVER_STEPS = """
    import json
    import numpy as np
    from atdm_sitl.plant.mjcf import SceneOptions
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.vehicle.loader import load_vehicle

    plant = Plant(load_vehicle(None), "atdm", scene=SceneOptions(variant="atdm", start_position_nwu_m=(0.0, 0.0, 5.0)))
    plant.set_rotor_commands(np.full(6, 0.7))
    plant.set_arm_targets(np.array([0.3, 0.1, -0.2, 0.4]), 0.5)
    for _ in range(25):
        plant.step(4)
    print(json.dumps({"qpos": plant.data.qpos.tolist(), "qvel": plant.data.qvel.tolist(), "compiled": plant._kernel.entry_points is not None}))
"""


def test_the_plant_steps_the_same_without_numba():
    pytest.importorskip("numba")
    without = _child(
        "import atdm_sitl.jit as jit\nassert not jit.HAVE_NUMBA\n" + textwrap.dedent(_HOVER_STEPS),
        ("numba", "llvmlite"),
    )
    assert without.returncode == 0, without.stderr
    python = json.loads(without.stdout)
    assert python["compiled"] is False  # no numba: the plant's Python step loop
    with_numba = _child(_HOVER_STEPS, ())
    assert with_numba.returncode == 0, with_numba.stderr
    compiled = json.loads(with_numba.stdout)
    assert compiled["compiled"] is True
    np.testing.assert_allclose(python["qpos"], compiled["qpos"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(python["qvel"], compiled["qvel"], rtol=0, atol=1e-7)


def test_the_autopilot_kernels_import_and_run_without_numba():
    code = """
        import atdm_sitl.jit as jit
        assert not jit.HAVE_NUMBA
        from atdm_sitl.autopilot.control import kernel as control_kernel
        from atdm_sitl.autopilot.estimation import kernel as estimation_kernel
        from atdm_sitl.plant import mujoco_c, step_kernel
        for fn in (control_kernel._quat_mul_scalar, estimation_kernel.sparsity, step_kernel.sensor_stage_flags):
            assert type(fn).__name__ == "function", type(fn)  # plain Python, not a numba dispatcher
        assert control_kernel._quat_mul_scalar(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0) == (0.0, 1.0, 0.0, 0.0)
        assert step_kernel.sensor_stage_flags(0, 0, 4, True, 8) == 8
        try:
            mujoco_c.call_model_data(0, 0, 0)
        except Exception as exc:
            print(type(exc).__name__, exc)
    """
    result = _child(code, ("numba", "llvmlite"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("MissingExtraError call_model_data")
    assert "needs the 'fast' extra" in result.stdout
