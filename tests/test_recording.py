"""Rerun recording: a real plant run to a real .rrd, verified by the real `rerun` CLI and read back
with rerun.chunk.RrdReader; SIGTERM / Ctrl-C mid-run in a subprocess; the loopback-only viewers."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner
from support.processes import reap

from atdm_sitl.cli import main
from atdm_sitl.errors import UsageError
from atdm_sitl.plant.mjcf import SceneOptions
from atdm_sitl.plant.plant import Plant
from atdm_sitl.recording import blueprint as bp
from atdm_sitl.recording.recorder import FlightRecorder, RecorderOptions, RecordTarget
from atdm_sitl.recording.review import RecordingFileError, check_recording
from atdm_sitl.recording.run import record_plant_run, sine_sweep
from atdm_sitl.recording.samples import ActuatorSample
from atdm_sitl.recording.viewer import WebPorts
from atdm_sitl.signals import sigterm_as_interrupt

RERUN = Path(sys.executable).parent / "rerun"
REPO = Path(__file__).resolve().parents[1]
DURATION_S = 2.0
THRUST_ARROW_M_PER_N = 0.015


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RERUN_APP_ONLY": "true"},
    )


def readline_within(proc: subprocess.Popen, timeout_s: float) -> str:
    """One line of the child's stdout, or "" if none came within the deadline."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


def read_chunks(path: Path):
    from rerun.chunk import RrdReader

    return RrdReader(path).stream().to_chunks()


def column(chunks, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(sim_time in us, values) of one temporal component of one entity, sorted by time."""
    times, values = [], []
    for c in chunks:
        if c.entity_path != "/" + entity or c.is_static:
            continue
        rb = c.to_record_batch()
        if component not in rb.schema.names:
            continue
        t = rb.column("sim_time").cast("int64").to_numpy() // 1000
        times.extend(t.tolist())
        values.extend(rb.column(component).to_pylist())
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


def static_value(chunks, entity: str, component: str):
    for c in chunks:
        if c.entity_path == "/" + entity and c.is_static:
            rb = c.to_record_batch()
            if component in rb.schema.names:
                return rb.column(component).to_pylist()[-1]
    raise KeyError(f"{entity} {component}")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, vehicle):
    """A short run: the vehicle climbing on 5 % above hover thrust while the arm swings, with every
    side channel fed. Returns the file, the chunks and what the plant had at each sample."""
    path = tmp_path_factory.mktemp("rec") / "flight.rrd"
    plant = Plant(vehicle, scene=SceneOptions(objects=(("crate", (0.05, 0.05, 0.05), (1.0, 0.5, 0.05), 0.2),)))
    truth = {}
    ee_site = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    uav_body = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "uav")
    hover = plant.hover_command()

    def source(rec: FlightRecorder, t: int) -> None:  # polled by the recorder on every sample
        assert t == plant.time_us and t not in truth
        truth[t] = (
            plant.data.xpos[uav_body].copy(),
            plant.rotor_state().thrust_n.copy(),
            plant.data.site_xpos[ee_site].copy(),
            plant.mount_wrench().force_frd_n.copy(),
        )
        if t % 100_000 == 0:
            alarm = 0x0008 if 1_000_000 <= t < 1_500_000 else 0
            rec.log_actuators(
                t,
                [
                    ActuatorSample(
                        "elbow", 1.5 + t * 1e-6, 30.0 + t * 1e-6, alarm, "OVER_TEMPERATURE" if alarm else ""
                    ),
                    ActuatorSample("gripper", 0.2, 28.0),
                ],
            )
            rec.log_bus(t, 0.25, t // 500_000)
            rec.log_link(t, 3.5, 0)
        if t == 500_000:
            rec.log_event(t, "info", "mode: MISSION")

    run = record_plant_run(
        plant,
        DURATION_S,
        path,
        arm_motion=sine_sweep(),
        rotor_commands=lambda t_s: np.full(6, 1.05 * hover),
        options=RecorderOptions(sample_rate_hz=50.0, flush_interval_s=0.5, thrust_arrow_m_per_n=THRUST_ARROW_M_PER_N),
        sources=[source],
    )
    return path, read_chunks(path), truth, run, plant


def test_file_passes_rerun_verify(recorded):
    path, *_ = recorded
    result = verify(path)
    assert result.returncode == 0, result.stdout + result.stderr


def test_entity_tree_mirrors_the_vehicle(recorded):
    _, chunks, _, _, plant = recorded
    paths = {c.entity_path for c in chunks}
    arm = "/world/uav/base/arm"
    chain = [arm + "".join(f"/link{k}" for k in range(1, i + 1)) for i in range(1, 8)]
    expected = {
        "/world",
        "/world/ground",
        "/world/uav",
        "/world/uav/base",
        arm,
        *chain,
        chain[-1] + "/end_effector",
        chain[-1] + "/finger_left",
        "/world/objects/crate",
        *(f"/world/uav/rotors/rotor{i}" for i in range(6)),
        "/world/uav/rotors/thrust",
        "/" + bp.SHAFTS,
        "/world/uav/base/capstans/elbow",
        "/world/uav/disturbance/force",
        "/world/uav/disturbance/torque",
        "/" + bp.ROTOR_THRUST,
        "/" + bp.DIST_FORCE,
        "/" + bp.DIST_TORQUE,
        "/" + bp.TENDONS,
        "/" + bp.joint_path("elbow", "actual"),
        "/" + bp.joint_path("elbow", "target"),
        "/" + bp.ACT_CURRENT + "/elbow",
        "/" + bp.ACT_TEMPERATURE + "/gripper",
        "/" + bp.ACT_ALARMS + "/elbow",
        "/" + bp.CAN + "/can0/load_fraction",
        "/" + bp.LINK_RTF,
        "/" + bp.LINK_TIMEOUTS,
        "/" + bp.EVENTS,
    }
    assert expected <= paths, sorted(expected - paths)
    # Every geom of the model is drawn, once, statically.
    shape_components = {"Boxes3D:half_sizes", "Ellipsoids3D:half_sizes", "Capsules3D:lengths", "Cylinders3D:lengths"}
    shapes = [c.entity_path for c in chunks if c.is_static and shape_components & set(c.to_record_batch().schema.names)]
    assert len(shapes) == len(set(shapes)) == plant.model.ngeom
    # One timeline, simulation time; no wall-clock timelines.
    assert {name for c in chunks for name in c.timeline_names} == {"sim_time"}


def test_uav_pose_and_thrust_match_the_plant(recorded):
    _, chunks, truth, run, _ = recorded
    times, translations = column(chunks, "world/uav", "Transform3D:translation")
    assert run.samples == len(times) == len(truth)
    assert np.all(np.diff(times) == 20_000)  # 50 Hz of sim time
    for t, tr in zip(times, translations):
        np.testing.assert_allclose(tr[0], truth[t][0], atol=2e-6)
    z = np.array([tr[0][2] for tr in translations])
    assert np.ptp(z) > 0.05  # open loop, it lifts off and tips: the comparison above is of a moving body
    times, thrust = column(chunks, bp.ROTOR_THRUST, "Scalars:scalars")
    for t, row in zip(times, thrust):
        np.testing.assert_allclose(row, truth[t][1], rtol=1e-12)
    assert max(max(r) for r in thrust) > 1.0
    times, arrows = column(chunks, "world/uav/rotors/thrust", "Arrows3D:vectors")
    for t, row in zip(times, arrows):  # six arrows per sample, along the rotor axes, scaled
        np.testing.assert_allclose(
            np.asarray(row), np.outer(truth[t][1] * THRUST_ARROW_M_PER_N, [0, 0, 1]), rtol=1e-6, atol=1e-7
        )
    times, force = column(chunks, bp.DIST_FORCE, "Scalars:scalars")
    for t, row in zip(times, force):
        np.testing.assert_allclose(row, truth[t][3], rtol=1e-12)


def _quat_xyzw_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_transform_chain_composes_to_mujoco_end_effector(recorded):
    """Composing the logged parent-relative transforms down the entity tree (as the viewer does) puts
    the end-effector where MuJoCo has it, at every sample."""
    _, chunks, truth, _, _ = recorded
    segments = ["world/uav", "world/uav/base", "world/uav/base/arm"]
    for k in range(1, 8):
        segments.append(f"{segments[-1]}/link{k}")
    segments.append(f"{segments[-1]}/end_effector")
    series = {}
    for e in segments:
        times, tr = column(chunks, e, "Transform3D:translation")
        if len(times):
            _, q = column(chunks, e, "Transform3D:quaternion")
            series[e] = (times, tr, q)
        else:
            series[e] = None
    sample_times = series["world/uav"][0]
    for idx in (0, len(sample_times) // 2, len(sample_times) - 1):
        t = sample_times[idx]
        rot, pos = np.eye(3), np.zeros(3)
        for e in segments:
            if series[e] is None:
                tr = static_value(chunks, e, "Transform3D:translation")[0]
                q = static_value(chunks, e, "Transform3D:quaternion")[0]
            else:
                times, trs, qs = series[e]
                i = int(np.searchsorted(times, t))
                assert times[i] == t
                tr, q = trs[i][0], qs[i][0]
            pos = pos + rot @ np.asarray(tr)
            rot = rot @ _quat_xyzw_to_matrix(q)
        np.testing.assert_allclose(pos, truth[t][2], atol=2e-5)


class _Poses:
    """The recording's transforms, composed down entity paths as the viewer does."""

    def __init__(self, chunks):
        self.static, self.temporal = {}, {}
        for c in chunks:
            rb = c.to_record_batch()
            if "Transform3D:translation" not in rb.schema.names:
                continue
            path = c.entity_path.lstrip("/")
            if c.is_static:
                self.static[path] = (
                    rb.column("Transform3D:translation").to_pylist()[-1][0],
                    rb.column("Transform3D:quaternion").to_pylist()[-1][0],
                )
        for path in {c.entity_path.lstrip("/") for c in chunks if not c.is_static}:
            times, tr = column(chunks, path, "Transform3D:translation")
            if len(times):
                self.temporal[path] = (times, tr, column(chunks, path, "Transform3D:quaternion")[1])

    def world(self, path: str, t: int) -> tuple[np.ndarray, np.ndarray]:
        parts = path.split("/")
        rot, pos = np.eye(3), np.zeros(3)
        for i in range(1, len(parts) + 1):
            prefix = "/".join(parts[:i])
            if prefix in self.temporal:
                times, trs, qs = self.temporal[prefix]
                k = int(np.searchsorted(times, t))
                assert times[k] == t
                tr, q = trs[k][0], qs[k][0]
            elif prefix in self.static:
                tr, q = self.static[prefix]
            else:
                continue  # a grouping entity (rotors, geoms, capstans): identity
            pos = pos + rot @ np.asarray(tr)
            rot = rot @ _quat_xyzw_to_matrix(q)
        return pos, rot


def test_every_geom_is_drawn_where_mujoco_has_it(recorded):
    """The last sample is the plant's final state: compose each geom entity's transforms to the world
    and compare with MuJoCo's geom_xpos / geom_xmat."""
    _, chunks, _, run, plant = recorded
    poses = _Poses(chunks)
    m, d = plant.model, plant.data
    mujoco.mj_forward(m, d)
    shape_components = {"Boxes3D:half_sizes", "Ellipsoids3D:half_sizes", "Capsules3D:lengths", "Cylinders3D:lengths"}
    geom_paths = {}
    for c in chunks:
        if c.is_static and shape_components & set(c.to_record_batch().schema.names):
            geom_paths[c.entity_path.lstrip("/")] = c
    checked = 0
    for g in range(m.ngeom):
        name = m.geom(g).name
        matches = [
            p
            for p in geom_paths
            if p.endswith("/" + name)
            or (name.startswith("prop") and p.endswith(f"rotor{name.removeprefix('prop')}/prop"))
            or (name == "ground" and p == "world/ground")
        ]
        assert len(matches) == 1, (name, matches)
        pos, rot = poses.world(matches[0], run.sim_time_us)
        np.testing.assert_allclose(pos, d.geom_xpos[g], atol=3e-5, err_msg=name)
        if not name.startswith("capstan_"):  # capstans spin about their own axis: drawn at rest
            np.testing.assert_allclose(rot, d.geom_xmat[g].reshape(3, 3), atol=1e-4, err_msg=name)
        checked += 1
    assert checked == m.ngeom


def test_side_channels_and_events(recorded):
    _, chunks, _, _, _ = recorded
    times, current = column(chunks, bp.ACT_CURRENT + "/elbow", "Scalars:scalars")
    assert len(times) == DURATION_S * 10 + 1
    np.testing.assert_allclose([c[0] for c in current], 1.5 + times * 1e-6)
    texts = [row[0] for row in column(chunks, bp.EVENTS, "TextLog:text")[1]]
    assert "mode: MISSION" in texts
    assert "actuator elbow: alarm OVER_TEMPERATURE" in texts
    assert "actuator elbow: alarms cleared" in texts
    assert texts[-1].startswith("recording closed after")
    _, targets = column(chunks, bp.joint_path("elbow", "target"), "Scalars:scalars")
    assert max(abs(v[0]) for v in targets) == pytest.approx(0.5, abs=0.01)


def test_record_target_validation(tmp_path):
    with pytest.raises(UsageError):
        RecordTarget()
    with pytest.raises(UsageError):
        RecordTarget(path=tmp_path / "x.txt")
    with pytest.raises(UsageError):
        RecorderOptions(sample_rate_hz=0)


_CHILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    import numpy as np
    from atdm_sitl.vehicle.loader import load_vehicle
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.recording.recorder import FlightRecorder, RecordTarget
    from atdm_sitl.signals import sigterm_as_interrupt

    plant = Plant(load_vehicle())
    plant.set_rotor_commands(np.full(6, plant.hover_command()))
    try:
        with sigterm_as_interrupt(), FlightRecorder(plant, RecordTarget(path=Path(sys.argv[1]))) as rec:
            while True:  # until signalled
                plant.step(20)
                if rec.sample(plant) and rec.samples == 60:
                    print("recording", flush=True)
    except KeyboardInterrupt:
        print(f"interrupted {rec.samples}", flush=True)
        sys.exit(130)
""")


def _rerun_stream_threads() -> int:
    names = []
    for tid in os.listdir("/proc/self/task"):
        try:
            names.append(Path(f"/proc/self/task/{tid}/comm").read_text().strip())
        except OSError:
            continue
    return sum(n in ("ChunkBatcher::c", "RecordingStream") for n in names)


def test_close_releases_the_streams_threads(tmp_path, vehicle):
    """rerun keeps a dropped stream's batcher and sender threads until a sweep of orphaned recordings;
    close() drops the recorder's and sweeps, so only the blueprint stream's pair is left (a rerun leak
    of its own, rerun-io/rerun#2116) and the count does not grow by four a recorder."""
    plant = Plant(vehicle, fix_uav=True)
    before = _rerun_stream_threads()
    for k in range(2):
        with FlightRecorder(plant, RecordTarget(path=tmp_path / f"r{k}.rrd")) as rec:
            assert _rerun_stream_threads() == before + 2 * k + 4  # its stream and the blueprint's, two each
            plant.step(10)
            rec.sample(plant)
        assert not hasattr(rec, "stream")
        rec.log_bus(plant.time_us, 0.5, 0)  # after close: nowhere to go, and no error
        rec.log_link(plant.time_us, 1.0, 0)
        assert _rerun_stream_threads() == before + 2 * k + 2


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_signal_mid_run_leaves_a_complete_file(tmp_path, sig):
    path = tmp_path / "signalled.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO
    )
    try:
        line = readline_within(proc, 60)  # the child has recorded 60 samples (or died)
        assert line.strip() == "recording", proc.stderr.read()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        reap(proc)
    assert proc.returncode == 130, err
    samples = int(out.split()[-1])
    assert verify(path).returncode == 0
    chunks = read_chunks(path)
    times, _ = column(chunks, "world/uav", "Transform3D:translation")
    assert len(times) == samples >= 60
    texts = [row[0] for row in column(chunks, bp.EVENTS, "TextLog:text")[1]]
    assert texts[-1] == f"recording closed after {samples} samples"


def test_sigterm_helper_restores_the_previous_handler():
    def mine(signum, frame):
        pass

    before = signal.signal(signal.SIGTERM, mine)
    try:
        with sigterm_as_interrupt():
            assert signal.getsignal(signal.SIGTERM) is not mine
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1.0)  # the handler runs between bytecodes; this sleep is interrupted
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, before)


def _listening_addresses(ports: set[int]) -> set[tuple[str, int]]:
    """(local address, port) of LISTEN sockets on the given ports, from /proc/net/tcp{,6}."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, port = local.split(":")
            if state == "0A" and int(port, 16) in ports:
                found.add((addr, int(port, 16)))
    return found


def test_web_recording_binds_loopback_only_and_stops_its_viewer(tmp_path, vehicle):
    plant = Plant(vehicle, fix_uav=True)
    ports = WebPorts.pick()
    target = RecordTarget(path=tmp_path / "live.rrd", viewer="web", grpc_port=ports.grpc_port, web_port=ports.web_port)
    with FlightRecorder(plant, target) as rec:
        assert _listening_addresses({ports.grpc_port, ports.web_port}) == {
            ("0100007F", ports.grpc_port),
            ("0100007F", ports.web_port),
        }
        assert rec.viewer_url.startswith(f"http://127.0.0.1:{ports.web_port}/")
        with urllib.request.urlopen(f"http://127.0.0.1:{ports.web_port}/", timeout=10) as page:
            assert page.status == 200
        for _ in range(10):
            plant.step(20)
            rec.sample(plant)
        viewer = rec.viewer
    assert viewer.poll() is not None  # our child, stopped on close
    assert verify(tmp_path / "live.rrd").returncode == 0


def test_check_recording_rejects_missing_and_foreign_files(tmp_path):
    with pytest.raises(RecordingFileError):
        check_recording(tmp_path / "missing.rrd")
    with pytest.raises(RecordingFileError):
        check_recording(tmp_path)
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording")
    with pytest.raises(RecordingFileError):
        check_recording(junk)


def test_review_cli_usage_errors(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["review", str(tmp_path / "missing.rrd")])
    assert result.exit_code == 2 and "no such recording" in result.output
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"PK\x03\x04 zip, not rrd")
    result = runner.invoke(main, ["review", str(junk), "--web"])
    assert result.exit_code == 2 and "not a Rerun recording" in result.output
    assert runner.invoke(main, ["review", "--help"]).exit_code == 0


def test_review_web_serves_the_file_on_loopback_then_stops(recorded):
    path, *_ = recorded
    ports = WebPorts.pick()
    cli = str(Path(sys.executable).parent / "atdm-sitl")
    proc = subprocess.Popen(
        [
            cli,
            "review",
            str(path),
            "--web",
            "--duration",
            "30",
            "--web-port",
            str(ports.web_port),
            "--grpc-port",
            str(ports.grpc_port),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    try:
        line = readline_within(proc, 60)
        assert line.startswith("web viewer (pid "), proc.stderr.read()
        viewer_pid = int(line.split("pid ")[1].split(")")[0])
        assert f"http://127.0.0.1:{ports.web_port}/" in line
        assert _listening_addresses({ports.grpc_port, ports.web_port}) == {
            ("0100007F", ports.grpc_port),
            ("0100007F", ports.web_port),
        }
        with urllib.request.urlopen(f"http://127.0.0.1:{ports.web_port}/", timeout=10) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        reap(proc)
    assert proc.returncode == 0, err
    assert "viewer stopped." in out
    assert not Path(f"/proc/{viewer_pid}").exists() or "zombie" in Path(f"/proc/{viewer_pid}/status").read_text()


def test_without_a_display_native_viewers_fail_as_usage_errors(tmp_path, vehicle, recorded, monkeypatch):
    """No DISPLAY here (CI): --spawn and native review must fail with a clear exit-2 message, no hang."""
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    plant = Plant(vehicle, fix_uav=True)
    with pytest.raises(UsageError, match="no display"):
        FlightRecorder(plant, RecordTarget(path=tmp_path / "x.rrd", viewer="spawn"))
    result = CliRunner().invoke(main, ["review", str(recorded[0])])
    assert result.exit_code == 2 and "no display" in result.output


def test_blueprint_travels_with_the_file_and_every_view_shows_recorded_data(recorded):
    from rerun.chunk import RrdReader

    path, chunks, *_ = recorded
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    origins, names = [], set()
    for c in reader.stream(store=store).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins.append(rb.column("ViewBlueprint:space_origin").to_pylist()[-1][0])
        for col in ("ViewBlueprint:display_name", "ContainerBlueprint:display_name"):
            if col in rb.schema.names:
                names.add(rb.column(col).to_pylist()[-1][0])
    assert {"Disturbance", "Arm tracking", "Motors", "Bus & link", "Events"} <= names
    assert "world" in origins
    recorded_paths = {c.entity_path.lstrip("/") for c in chunks}
    stale = [o for o in origins if not any(p == o or p.startswith(o + "/") for p in recorded_paths)]
    assert not stale, stale


def test_serial_variant_records_without_tendons(tmp_path, vehicle):
    plant = Plant(vehicle, "serial", fix_uav=True)
    path = tmp_path / "serial.rrd"
    run = record_plant_run(plant, 0.4, path, arm_motion=sine_sweep())
    assert verify(path).returncode == 0
    chunks = read_chunks(path)
    paths = {c.entity_path for c in chunks}
    assert "/" + bp.TENDONS not in paths and "/world/uav/base/capstans/elbow" not in paths
    times, angles = column(chunks, bp.joint_path("elbow", "actual"), "Scalars:scalars")
    assert len(times) == run.samples
    assert angles[-1][0] == pytest.approx(plant.arm_state().angles_rad[0], abs=1e-12)


def test_recording_does_not_perturb_the_physics(tmp_path, vehicle):
    """Sampling refreshes MuJoCo's derived quantities (mj_forward through the plant's readouts) but
    must leave the trajectory bit-identical: a study may record without changing its results."""

    def controls(plant):
        hover = plant.hover_command()
        return (lambda t_s: np.full(6, 1.05 * hover)), sine_sweep()

    plain = Plant(vehicle)
    rotors, arm = controls(plain)
    while plain.time_us < 1_000_000:
        plain.set_rotor_commands(rotors(plain.time_s))
        plain.set_arm_targets(arm(plain.time_s))
        plain.step(20)  # the control period record_plant_run uses at 50 Hz
    recorded = Plant(vehicle)
    rotors, arm = controls(recorded)
    record_plant_run(recorded, 1.0, tmp_path / "same.rrd", arm_motion=arm, rotor_commands=rotors)
    assert recorded.time_us == plain.time_us
    assert np.array_equal(recorded.data.qpos, plain.data.qpos)
    assert np.array_equal(recorded.data.qvel, plain.data.qvel)


def test_batch_attitude_matches_the_frames_module():
    from atdm_sitl.recording.layout import euler_zyx
    from atdm_sitl.rotations import euler_zyx_from_matrix, from_matrix, matrix_from_euler_zyx

    rng = np.random.default_rng(7)
    angles = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3))
    quats = np.array([from_matrix(matrix_from_euler_zyx(*a)) for a in angles])
    expected = np.array([euler_zyx_from_matrix(matrix_from_euler_zyx(*a)) for a in angles])
    np.testing.assert_allclose(euler_zyx(quats), expected, atol=1e-9)


def test_can_feed_names_the_alarm_flags_of_each_drive(vehicle):
    """The recorder's actuator readout: no alarm reads as an empty name, a latched one by its flags."""
    from atdm_sitl.can.devices.qdd_ne30 import QddNe30, QddParams
    from atdm_sitl.can.devices.xm430 import Xm430
    from atdm_sitl.can.dynamixel_codec import HardwareError
    from atdm_sitl.can.innfos_commands import Alarm
    from atdm_sitl.sim.can_feed import actuator_sample

    qdd = QddNe30(1, QddParams.from_config(vehicle.qdd))
    xm = Xm430(4, stall_torque_n_m=vehicle.xm430.stall_torque_n_m)
    assert actuator_sample("elbow", qdd).alarm_text == "" and actuator_sample("elbow", qdd).alarm_bits == 0
    assert actuator_sample("roll", xm).alarm_text == ""
    qdd.inject_alarm(int(Alarm.POSITION_STEP | Alarm.OVER_VOLTAGE))
    xm.inject_alarm(int(HardwareError.OVERHEATING))
    assert set(actuator_sample("elbow", qdd).alarm_text.split("|")) == {"POSITION_STEP", "OVER_VOLTAGE"}
    assert actuator_sample("roll", xm).alarm_text == "OVERHEATING"
