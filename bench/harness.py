"""Benchmarks measured side by side in one run (``atdm-sitl bench``): what each layer costs on this machine.

Every measurement uses the real components (the real atdm MuJoCo model, real loopback sockets, the
embedded autopilot as its own process) and returns :class:`Figure` rows, each with its target (bench/RESULTS.md)
where there is one:

==========================  =================================================  ===========================
row                         what                                               target
==========================  =================================================  ===========================
``mj_step``                 bare ``mujoco.mj_step`` of the atdm model,         (the physics, MuJoCo's
                            hovering at 10 m (no contacts)                     defaults)
``plant_step``              ``Plant.step`` (rotor lag, tendons, drives; no
                            collision detection in flight, sensors left to
                            the readout) + truth, hovering
``hil_echo``                plant + sensors + HIL server in lockstep against   >= 40x real time; bridge
                            an echo peer process that keeps it hovering;       <= 3x the physics
                            placed like the embedded autopilot
                            (``--lockstep-cpu auto``)
``hil_floor``               4 bare mj_step + one lockstep round trip with the  (hil_echo without the bridge)
                            echo peer per tick, no bridge work
``tick_*``                  each stage of a tick on its own (physics, readout,
                            sensors, encode, decode, actuation), us per tick
``sitl_embedded``           a ``Session`` with the embedded autopilot          >= 20x real time
                            (separate process, lockstep) in a hover (armed
                            and taken off by a tiny ground station)
``wc1_both_arms``           working condition 1, both arms                     < 2 s wall
``wc1_sweep``               the WC1 sweep                                      < 30 s wall
``can_round_trip``          InnfosDriver CVP request -> reply on the simulated
                            bus (no physics)
``can_devices_step``        the actuator rig's buses + 5 devices per 1 ms      < one mj_step
                            step, idle
``recording_overhead``      plant + FlightRecorder vs plant alone (CPU)
``case_overhead_s``         a campaign worker's case beyond its simulation:    <= 0.5 s wall (warm)
                            start to lockstep engaged + teardown, warm (and
                            ``case_overhead_cold_s``, its first case;
                            bench/bench_campaign.py)
``campaign_scaling``        the same WC2 cases with ``--jobs 2`` over          >= 1.7 on 2 cores
                            ``--jobs 1``, simulated s per wall s (each in
                            ``campaign_jobs1_rtf``, ``campaign_jobs2_rtf``)
``grasp_session``           one aerial-grasp flight (the session of ``atdm-sitl  >= 25x real time
                            run --scenario grasp --can``, the mission script
                            flying it): sim s / wall s (bench/bench_grasp.py)
``grasp_cpu_*``             where that flight's wall time goes: CPU seconds
                            of the simulator, the autopilot and the mission
                            script per wall second
==========================  =================================================  ===========================

``quick=True`` shrinks every duration so the whole run takes seconds (for tests: figures then mean
little), except the grasp flight, a whole mission (``grasp=False`` skips it). Wall time is used for
pacing figures only; nothing here asserts on them.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import socket
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True, slots=True)
class Figure:
    """One measured figure. ``target``/``target_kind``: ``min`` (value must be >= target), ``max``
    (<=), or None. ``ratio`` = value / target (how far from the target, > 1 is above it)."""

    name: str
    what: str
    value: float
    unit: str
    target: float | None = None
    target_kind: str | None = None

    @property
    def met(self) -> bool | None:
        if self.target is None or not math.isfinite(self.value):
            return None
        return self.value >= self.target if self.target_kind == "min" else self.value <= self.target

    @property
    def ratio(self) -> float | None:
        return None if self.target is None else self.value / self.target

    def as_dict(self) -> dict:
        return {**asdict(self), "met": self.met, "ratio": self.ratio}


@dataclass(frozen=True, slots=True)
class BenchReport:
    machine: dict
    figures: tuple[Figure, ...]

    def as_dict(self) -> dict:
        return {"machine": self.machine, "figures": {f.name: f.as_dict() for f in self.figures}}


def machine() -> dict:
    """nproc, the CPU model (/proc/cpuinfo) and the 1-minute load when the run started."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {"nproc": os.cpu_count(), "cpu": model, "load_1min": round(load, 2)}


# ---------------------------------------------------------------------------------------------------

#: Flight state of the HIL benchmark: the UAV starts this high (NWU z of its body) and hovers, so
#: nothing touches the ground. A flight simulator spends its time in the air; on the ground the
#: landing-gear contacts make mj_step ~3.5x dearer (31 vs 8.8 us measured here) and would hide the bridge.
BENCH_ALTITUDE_M = 10.0
#: hil_echo alternates this much simulation time of the loop with as much bare physics.
_CHUNK_S = 0.2
#: Bare physics is restarted from the hover snapshot this often (sim steps) so an uncontrolled
#: vehicle stays in the same flight state (level, no contacts) for the whole measurement.
_RESTART_STEPS = 250


@dataclass(frozen=True, slots=True)
class EchoPeerParams:
    """What the echo peer process needs (picklable: it is handed to a spawned process)."""

    port: int
    cpu: int | None
    #: How long the peer polls for the next HIL_SENSOR before it sleeps (the spread placement).
    busy_wait_s: float
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # rotational diagonal of the vehicle's mass matrix
    mixer: tuple[tuple[float, float, float, float], ...]  # rotor thrust = mixer @ (T, tau_x, tau_y, tau_z)
    max_thrust_n: float
    gravity_m_s2: float
    #: HIL_STATE_QUATERNION interval the peer asks for; 5000 us is what PX4 asks for.
    ground_truth_interval_us: int = 5000


def echo_peer_params(plant, port: int, cpu: int | None, busy_wait_s: float = 0.0) -> EchoPeerParams:
    """Mass, inertia and mixer of ``plant``'s vehicle for the echo peer's hover controller."""
    import mujoco

    rotors = plant.vehicle.rotors
    pos = rotors.positions_frd_m()
    # Thrust along -z (FRD) at r gives the moment r x (0, 0, -T) = (-y T, x T, 0); the reaction yaw
    # moment is +direction * km * T (RotorModel.yaw_moment_frd_n_m).
    effect = np.vstack(
        [
            np.ones(rotors.count),
            -pos[:, 1],
            pos[:, 0],
            np.asarray(rotors.directions, dtype=float) * rotors.moment_coefficient_m,
        ]
    )
    mixer = np.linalg.pinv(effect)
    full = np.zeros((plant.model.nv, plant.model.nv))
    mujoco.mj_fullM(plant.model, plant.data, full)
    dof = int(plant.model.jnt_dofadr[plant.model.joint("uav_free").id])
    inertia = tuple(float(full[dof + 3 + i, dof + 3 + i]) for i in range(3))
    mass = float(np.sum(plant.model.body_mass))
    return EchoPeerParams(
        port,
        cpu,
        busy_wait_s,
        mass,
        inertia,
        tuple(tuple(float(v) for v in row) for row in mixer),
        float(rotors.max_thrust_n),
        float(plant.vehicle.environment.gravity_m_s2),
    )


class EchoFlightStack:
    """The echo peer's protocol end, sans I/O: :meth:`handshake` and :meth:`feed` return the bytes to
    send. A measuring instrument, not an autopilot.

    Like PX4 it sends one HEARTBEAT and asks for HIL_STATE_QUATERNION (at 5 ms), then answers every
    HIL_SENSOR at once with a valid HIL_ACTUATOR_CONTROLS (armed, lockstep flag) for that time. To
    keep the vehicle in the air for the whole benchmark it runs a tiny PID hold of level attitude
    (yaw 0) and of the first reported altitude on the ground truth, through a fixed pseudo-inverse
    mixer: scalar Python, a few microseconds, in :meth:`settle`, which the peer calls after the
    replies went out (as PX4's rate loop answers with the controls it has). It parses only what it
    needs: frames are split by their length byte and only HIL_SENSOR's time_usec and
    HIL_STATE_QUATERNION's fields are read; CRCs are not checked (the plant on loopback is trusted;
    the plant's own decoder is what is under test).
    """

    # Gains as accelerations: attitude w_n 15 rad/s, zeta 0.8 (the rotor lag, 12.5/25 ms, is well
    # inside); yaw softer (the reaction moment is small); altitude w_n 2 rad/s; the integrators take
    # out the arm's COM offset and the thrust error.
    KP, KD, KI = 225.0, 24.0, 150.0
    KP_YAW, KD_YAW = 22.5, 12.0
    KP_Z, KD_Z, KI_Z = 4.0, 3.2, 1.0

    def __init__(self, params: EchoPeerParams) -> None:
        import struct

        from atdm_sitl.mavlink import hil_messages as hm
        from atdm_sitl.mavlink import hil_protocol as hp
        from atdm_sitl.mavlink.codec import frame_of_payload

        self.params = params
        self._frame = frame_of_payload
        self._sensor_id = hm.HilSensor.SPEC.msg_id
        self._gt_id = hm.HilStateQuaternion.SPEC.msg_id
        self._gt = hm.HilStateQuaternion.SPEC.payload
        self._time_usec = struct.Struct("<Q")
        self._reply = hm.ActuatorControls.SPEC
        self._mode, self._flags = hp.MODE_FLAG_CUSTOM | hp.MODE_FLAG_ARMED, hp.FLAG_LOCKSTEP
        # The reply's payload in wire order is time_usec, flags (8 bytes each), then controls and mode:
        # that tail is packed when the controls change (settle), not for every reply.
        self._head = struct.Struct("<QQ")
        self._tail_layout = struct.Struct("<16fB")
        assert self._head.size + self._tail_layout.size == self._reply.payload.size
        self.controls = [0.0] * 16
        self._tail = self._tail_layout.pack(*self.controls, self._mode)
        self._integ = [0.0, 0.0, 0.0, 0.0]
        self._alt_ref: float | None = None
        self._last_gt_us = 0
        self._truths: list[bytes] = []  # HIL_STATE_QUATERNION payloads fed, not yet settled
        self._last_sensor_us = self._period_us = 0
        self._next: tuple[int, bytes] | None = None  # (time_usec, reply frame) built ahead by settle()
        self._buf = b""
        self._seq = 0
        self.replies = 0

    def handshake(self) -> bytes:
        from atdm_sitl.mavlink import hil_messages as hm
        from atdm_sitl.mavlink.codec import MavCodec, mavlink

        codec = MavCodec(1, 1)
        return codec.encode_value(
            hm.Heartbeat(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
        ) + codec.encode_value(
            hm.CommandLong(
                1,
                200,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                param1=float(hm.HilStateQuaternion.SPEC.msg_id),
                param2=float(self.params.ground_truth_interval_us),
            )
        )

    def feed(self, data: bytes) -> bytes:
        """Bytes from the plant in; one HIL_ACTUATOR_CONTROLS per complete HIL_SENSOR out, with the
        controls as of the last :meth:`settle`."""
        buf = self._buf + data if self._buf else data
        i, n, times = 0, len(buf), []
        while n - i >= 12:
            if buf[i] != 0xFD:
                i += 1  # not a frame start (not on this link); resynchronise anyway
                continue
            length = buf[i + 1]
            stop = i + 12 + length
            if stop > n:
                break
            msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            if msg_id == self._sensor_id:
                times.append(self._time_usec.unpack_from(buf, i + 10)[0])
            elif msg_id == self._gt_id:
                self._truths.append(buf[i + 10 : i + 10 + length])
            i = stop
        self._buf = buf[i:]
        out = b""
        for t_us in times:
            if self._next is not None and self._next[0] == t_us:
                out += self._next[1]  # the frame settle() built for this time, with this sequence number
            else:
                out += self._reply_frame(t_us)
            self._seq = (self._seq + 1) & 0xFF
            if self._last_sensor_us:
                self._period_us = t_us - self._last_sensor_us
            self._last_sensor_us = t_us
        self._next = None
        self.replies += len(times)
        return out

    def settle(self) -> None:
        """Run the hover controller on the ground truth fed since the last call, then build the
        reply to the next HIL_SENSOR expected (one period on), so that reply leaves without work."""
        if self._truths:
            for payload in self._truths:
                self._control(self._gt.unpack(payload + bytes(self._gt.size - len(payload))))
            self._truths.clear()
            self._tail = self._tail_layout.pack(*self.controls, self._mode)
        if self._period_us > 0:
            t_us = self._last_sensor_us + self._period_us
            self._next = (t_us, self._reply_frame(t_us))

    def _reply_frame(self, t_us: int) -> bytes:
        return self._frame(self._reply, self._seq, 1, 1, self._head.pack(t_us, self._flags) + self._tail)

    def _control(self, v: tuple) -> None:
        """PID on one HIL_STATE_QUATERNION (wire order: time, q wxyz, p q r, lat lon alt, vx vy vz, ...)."""
        t_us, w, x, y, z, p, q, r = v[:8]
        alt_m, climb_m_s = v[10] * 1e-3, -v[13] * 1e-2
        dt = (t_us - self._last_gt_us) * 1e-6 if self._last_gt_us else 0.0
        self._last_gt_us = t_us
        if self._alt_ref is None:
            self._alt_ref = alt_m
        sgn = 2.0 if w >= 0 else -2.0
        ex, ey, ez = sgn * x, sgn * y, sgn * z  # small-angle error from level, yaw 0 (body axes)
        integ = self._integ
        integ[0] += ex * dt
        integ[1] += ey * dt
        integ[3] += (self._alt_ref - alt_m) * dt
        ix, iy, iz = self.params.inertia_kg_m2
        tau_x = -ix * (self.KP * ex + self.KD * p + self.KI * integ[0])
        tau_y = -iy * (self.KP * ey + self.KD * q + self.KI * integ[1])
        tau_z = -iz * (self.KP_YAW * ez + self.KD_YAW * r)
        cos_tilt = max(0.5, 1.0 - 2.0 * (x * x + y * y))
        prm = self.params
        thrust = (
            prm.mass_kg
            * (prm.gravity_m_s2 + self.KP_Z * (self._alt_ref - alt_m) - self.KD_Z * climb_m_s + self.KI_Z * integ[3])
            / cos_tilt
        )
        t_max = prm.max_thrust_n
        for k, (a, b, c, d) in enumerate(prm.mixer):
            t = a * thrust + b * tau_x + c * tau_y + d * tau_z
            self.controls[k] = math.sqrt(min(t_max, max(0.0, t)) / t_max)  # thrust ~ u^2


def _echo_peer(params: EchoPeerParams, ready) -> None:
    """The echo peer process: :class:`EchoFlightStack` on a TCP client socket; exits on EOF."""
    from atdm_sitl.mavlink.stream_io import BusyWait, send_all

    if params.cpu is not None:
        os.sched_setaffinity(0, {params.cpu})  # the placement's flight-stack core
    stack = EchoFlightStack(params)
    sock = socket.create_connection(("127.0.0.1", params.port), timeout=5.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.sendall(stack.handshake())
    sock.setblocking(False)
    wait = BusyWait(params.busy_wait_s)
    ready.set()
    while True:
        # Lockstep: the plant is silent only while it computes (or while the benchmark runs bare
        # physics between chunks); EOF ends the run.
        data = wait.receive(sock, 60.0)
        if data is None:
            return
        out = stack.feed(data) if data else b""
        if out and send_all(sock, out, 5.0) is None:
            return
        stack.settle()  # the reply is out: now the controller, while the plant steps


@contextmanager
def _echo_peer_running(plant, server, placement):
    """The echo peer process (:func:`_echo_peer`, flying ``plant``'s vehicle) connecting to ``server``
    for the with-block; afterwards the connection is closed (the peer exits on EOF) and the process
    reaped, terminated if it did not exit."""
    ctx = mp.get_context("spawn")
    ready = ctx.Event()  # held here while the child starts: it unpickles the event's semaphore
    params = echo_peer_params(plant, server.port, placement.flight_stack_cpu, placement.busy_wait_s)
    peer = ctx.Process(target=_echo_peer, args=(params, ready), daemon=True)
    peer.start()
    try:
        yield peer
    finally:
        server.disconnect()
        peer.join(5.0)
        if peer.is_alive():
            peer.terminate()


def _hovering_plant(vehicle):
    """A plant in the benchmark's flight state: at BENCH_ALTITUDE_M, rotors spun up to hover, arm
    forces of the stowed arm applied; returns (plant, its MuJoCo state snapshot)."""
    import mujoco

    from atdm_sitl.plant.mjcf import SceneOptions
    from atdm_sitl.plant.plant import Plant

    plant = Plant(vehicle, scene=SceneOptions(start_position_nwu_m=(0.0, 0.0, BENCH_ALTITUDE_M)))
    plant.set_rotor_commands(np.full(plant.vehicle.rotors.count, plant.hover_command()))
    plant.step(100)  # rotor lag (12.5 ms) long settled; the vehicle has dropped a few cm
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    snapshot = np.empty(mujoco.mj_stateSize(plant.model, spec))
    mujoco.mj_getState(plant.model, plant.data, snapshot, spec)
    # Collision detection back on in the model: a bare mj_step of it is MuJoCo's default physics
    # (the plant skips the broadphase in flight again at its next step, Plant(contact_culling=...)).
    plant.state_changed()
    return plant, snapshot


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; NaN elsewhere or if gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _bare_steps_wall(plant, snapshot, steps: int) -> tuple[float, int]:
    """Wall time of ``steps`` bare mj_steps from the hover snapshot (restarted every _RESTART_STEPS,
    outside the timed region) and the most contacts seen (0 in flight)."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    m, d = plant.model, plant.data
    wall, done, contacts = 0.0, 0, 0
    while done < steps:
        mujoco.mj_setState(m, d, snapshot, spec)
        chunk = min(_RESTART_STEPS, steps - done)
        t = time.perf_counter()
        for _ in range(chunk):
            mujoco.mj_step(m, d)
        wall += time.perf_counter() - t
        contacts = max(contacts, d.ncon)
        done += chunk
    return wall, contacts


def physics(vehicle, sim_s: float) -> tuple[Figure, Figure, float, float]:
    """Bare mj_step and Plant.step + truth over ``sim_s``, both in the benchmark's flight state
    (hovering at BENCH_ALTITUDE_M, no contacts); also returns both wall times per sim second.

    Bare: ``mujoco.mj_step`` with the hover thrusts and the arm's forces held, restarted from the
    hover snapshot every 250 steps (outside the timed region) so the uncontrolled vehicle never
    leaves that state. Plant: ``Plant.step(4)`` + ``truth()`` (one sensor tick) the same way.
    """
    import mujoco

    steps = max(4, int(sim_s * 1000))
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    bare, snapshot = _hovering_plant(vehicle)
    t_bare, contacts = _bare_steps_wall(bare, snapshot, steps)
    plant, snapshot = _hovering_plant(vehicle)
    t_plant, done = 0.0, 0
    while done < steps:
        mujoco.mj_setState(plant.model, plant.data, snapshot, spec)
        plant.state_changed()
        chunk = min(_RESTART_STEPS, steps - done) // 4 or 1
        t = time.perf_counter()
        for _ in range(chunk):
            plant.step(4)
            plant.truth()
        t_plant += time.perf_counter() - t
        contacts = max(contacts, plant.data.ncon)
        done += 4 * chunk
    sim = steps * 1e-3
    where = f"hovering at {BENCH_ALTITUDE_M:g} m" + (f", {contacts} contacts!" if contacts else ", no contacts")
    return (
        Figure("mj_step", f"bare mujoco.mj_step, atdm model, {where}", sim / t_bare, "x real time"),
        Figure(
            "plant_step",
            f"Plant.step + truth (rotors, tendons, drives; collision detection and sensors "
            f"skipped where nothing sees them), {where}",
            sim / t_plant,
            "x real time",
        ),
        t_bare / sim,
        t_plant / sim,
    )


def hil_echo(vehicle, sim_s: float, bare_s_per_sim_s: float, lockstep_cpu: str | int = "auto") -> list[Figure]:
    """Plant + HIL server in lockstep against the echo peer, the vehicle hovering (the flight state of
    :func:`physics`); real-time factor and ratio to bare physics.

    ``lockstep_cpu`` (:mod:`atdm_sitl.sim.affinity`): where the simulation thread and the peer run and
    how they wait, resolved as ``atdm-sitl run`` resolves it for the embedded autopilot (``auto``:
    spread on an idle machine, paired with a core to spare, else left to the scheduler).

    Two measurements of ``sim_s`` each, one after the other. The real-time factor is the loop as a
    session runs it: ``sim_s`` of lockstep without a pause. The ratio to bare physics pairs each
    0.2 s chunk of the loop with 0.2 s of bare mj_step on the same thread right after it (median
    over the pairs): on a shared machine that is far steadier than dividing by a figure measured
    seconds earlier (``bare_s_per_sim_s``, also shown). Those chunks are not the real-time factor
    (their own is shown beside the ratio): in every bare chunk the peer's wait outlasts its poll
    budget, so the chunk's first tick wakes a sleeping peer (~0.1 ms). If the vehicle does not stay
    airborne the figures are NaN, not a ground figure.
    """
    from atdm_sitl.mavlink.hil_server import HilServer
    from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
    from atdm_sitl.sim.affinity import ThreadPin, resolve_placement
    from atdm_sitl.sim.arm_channels import ArmChannelMap
    from atdm_sitl.sim.lockstep import LockstepConfig, LockstepLoop

    placement = resolve_placement(lockstep_cpu, "echo")
    plant, _ = _hovering_plant(vehicle)
    reference, snapshot = _hovering_plant(vehicle)  # bare mj_step, same model and flight state
    with HilServer(0, busy_wait_s=placement.busy_wait_s) as server:
        sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(0))
        loop = LockstepLoop(plant, sensors, server, ArmChannelMap(vehicle), config=LockstepConfig(connect_timeout_s=20))
        with _echo_peer_running(plant, server, placement) as peer:
            loop.run(0.05)  # connect; the free-run phase is paced at real time, not measured
            if not loop.lockstep:
                loop.run(0.5)
            loop_walls, bare_walls, done_s = [], [], 0.0
            bare_cpu = 0.0
            with ThreadPin(placement.plant_cpu):
                # The loop as a session runs it. CPU time is far less sensitive to other processes
                # than wall time: the simulation thread's and the echo peer process's.
                peer_cpu0 = _process_cpu_s(peer.pid)
                t, c = time.perf_counter(), time.thread_time()
                loop.run(sim_s)
                wall = time.perf_counter() - t
                loop_cpu = time.thread_time() - c
                peer_cpu = _process_cpu_s(peer.pid) - peer_cpu0
                # The loop and its reference interleaved in short chunks on the same (pinned or not)
                # thread, so a load spike from another process hits both alike; the ratio is the
                # median of the per-chunk ratios. The peer is idle (asleep in its wait) while the
                # bare chunks run.
                while done_s < sim_s - 1e-9:
                    chunk_s = min(_CHUNK_S, sim_s - done_s)
                    t = time.perf_counter()
                    loop.run(chunk_s)
                    loop_walls.append(time.perf_counter() - t)
                    c = time.thread_time()
                    bare_walls.append(_bare_steps_wall(reference, snapshot, max(1, round(chunk_s * 1000)))[0])
                    bare_cpu += time.thread_time() - c
                    done_s += chunk_s
            truth = plant.truth()
    per_sim = wall / sim_s
    height_m = -float(truth.position_ned_m[2])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    pin = f"{placement.name} (policy {lockstep_cpu}, load {load:.1f})"
    what = f"plant + HIL server, lockstep vs echo peer, hovering, {pin}"
    if loop.counters.lockstep_timeouts:  # a stalled peer (a very busy machine): the figure includes them
        what += f", {loop.counters.lockstep_timeouts} lockstep timeouts"
    if truth.on_ground or height_m < BENCH_ALTITUDE_M / 2:
        what += f" -- INVALID: height {height_m:.1f} m, on_ground {truth.on_ground}"
        per_sim = float("nan")
    ticks = sim_s / 0.004
    # CPU time is far less sensitive to other processes than wall time: the loop's CPU (simulation
    # thread + echo peer process) over bare mj_step's CPU, and both per 4 ms tick.
    cpu_note = (
        f"; CPU per tick: simulation thread {loop_cpu / ticks * 1e6:.0f} us + peer {peer_cpu / ticks * 1e6:.0f} us"
        f" vs bare mj_step x4 {bare_cpu / ticks * 1e6:.0f} us = {(loop_cpu + peer_cpu) / max(bare_cpu, 1e-9):.2f}x"
    )
    ratios = sorted(lw / bw for lw, bw in zip(loop_walls, bare_walls))
    ratio = ratios[len(ratios) // 2] if math.isfinite(per_sim) else float("nan")
    chunked_x = sim_s / sum(loop_walls)
    return [
        Figure("hil_echo", what, 1 / per_sim, "x real time", 40.0, "min"),
        Figure(
            "hil_over_mj_step",
            f"HIL loop wall / bare mj_step wall, same flight state, median of "
            f"{len(ratios)} interleaved {_CHUNK_S:g} s chunks (the loop's chunks ran at {chunked_x:.1f}x; "
            f"vs the separate mj_step row: {per_sim / bare_s_per_sim_s:.2f}){cpu_note}",
            ratio,
            "x",
            3.0,
            "max",
        ),
    ]


def lockstep_floor(vehicle, sim_s: float, lockstep_cpu: str | int = "auto") -> Figure:
    """What any bridge costs at the least against the echo peer: per tick four bare ``mj_step`` of
    the hovering model plus one lockstep round trip (a HIL_SENSOR packed and sent, the peer's reply
    read) -- no truth, sensors, decoding or actuation: the loop with MuJoCo's default step and no
    bridge. (Not a strict ceiling of ``hil_echo``: the plant's steps skip what nobody sees, collision
    detection in flight and the sensor stage, which a bare mj_step computes.) Interleaved with bare
    physics in chunks like :func:`hil_echo`, same pinning."""
    import mujoco

    from atdm_sitl.mavlink import hil_messages as hm
    from atdm_sitl.mavlink import hil_protocol as hp
    from atdm_sitl.mavlink.codec import HEADER_LEN_V2, pack_frame
    from atdm_sitl.mavlink.hil_server import HilServer
    from atdm_sitl.sim.affinity import ThreadPin, resolve_placement

    placement = resolve_placement(lockstep_cpu, "echo")
    plant, snapshot = _hovering_plant(vehicle)
    reference, _ = _hovering_plant(vehicle)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    m, d = plant.model, plant.data
    # A level IMU reading with mag and baro: the payload of a typical tick (the peer reads only the time).
    values = (
        0,
        0.0,
        0.0,
        -9.81,
        0.0,
        0.0,
        0.0,
        0.2,
        0.0,
        0.4,
        1013.0,
        0.0,
        10.0,
        15.0,
        hp.FIELDS_ACCEL | hp.FIELDS_GYRO | hp.FIELDS_MAG | hp.FIELDS_BARO,
        0,
    )
    with HilServer(0, busy_wait_s=placement.busy_wait_s) as server, _echo_peer_running(plant, server, placement):
        if not server.accept(20.0):
            return Figure("hil_floor", "echo peer did not connect", float("nan"), "x real time")
        server.receive(1.0)  # its handshake
        floor_walls, bare_walls, done_s, seq, t_us = [], [], 0.0, 0, 0
        with ThreadPin(placement.plant_cpu):
            while done_s < sim_s - 1e-9:
                ticks = max(1, round(min(_CHUNK_S, sim_s - done_s) / 0.004))
                start = time.perf_counter()
                for k in range(ticks):
                    if k % (_RESTART_STEPS // 4) == 0:
                        mujoco.mj_setState(m, d, snapshot, spec)  # stay in the hover state
                    t_us += 4000
                    server.send(pack_frame(hm.HilSensor.SPEC, seq, 1, 200, (t_us, *values[1:])), 1.0)
                    seq = (seq + 1) & 0xFF
                    reply = server.receive(0.25)
                    while server.connected and (
                        len(reply) < HEADER_LEN_V2 or len(reply) < HEADER_LEN_V2 + reply[1] + 2
                    ):
                        reply += server.receive(0.25)
                    for _ in range(4):
                        mujoco.mj_step(m, d)
                floor_walls.append(time.perf_counter() - start)
                bare_walls.append(_bare_steps_wall(reference, snapshot, 4 * ticks)[0])
                done_s += ticks * 0.004
    ratios = sorted(f / b for f, b in zip(floor_walls, bare_walls))
    return Figure(
        "hil_floor",
        f"no bridge vs the echo peer: 4 bare mj_step (MuJoCo's defaults) + one lockstep round "
        f"trip per tick, no bridge work, {placement.name}; {ratios[len(ratios) // 2]:.2f}x the wall of bare mj_step "
        f"(median of {len(ratios)} interleaved chunks)",
        done_s / sum(floor_walls),
        "x real time",
    )


def bridge_parts(vehicle, ticks: int) -> list[Figure]:
    """What each stage of one lockstep tick costs on its own, in wall us per tick (median over
    ``ticks`` hover ticks on this thread; the socket round trip is :func:`lockstep_floor`'s):

    - ``tick_mj_step_x4``: four bare ``mj_step`` (the physics the tick must do at least);
    - ``tick_plant_step``: ``Plant.step(4)`` after a readout (rotor lag, tendons, drives; its first
      step reuses the readout's position and velocity stages);
    - ``tick_truth``: ``Plant.truth()`` (the same-instant ``mj_forward`` and the frame conversions);
    - ``tick_sensors``, ``tick_encode``: the sensor models and the HIL_SENSOR (+ HIL_GPS) frame;
    - ``tick_decode``, ``tick_actuate``: the reply's HIL_ACTUATOR_CONTROLS decoded, then its motor
      channels mapped onto the rotors (the loop's check for changed arm channels not included).

    The loop runs these in this order per tick (:mod:`atdm_sitl.sim.lockstep`); their sum plus one
    round trip is what :func:`hil_echo` should measure, give or take the caches a real loop shares
    with the peer's process.
    """
    import mujoco

    from atdm_sitl.autopilot.hil_client import actuator_controls
    from atdm_sitl.autopilot.interfaces import ControlOutput
    from atdm_sitl.mavlink import hil_messages as hm
    from atdm_sitl.mavlink.codec import MavCodec
    from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
    from atdm_sitl.sim.arm_channels import ArmChannelMap
    from atdm_sitl.sim.lockstep import encode_sensor_frames

    plant, snapshot = _hovering_plant(vehicle)
    reference, _ = _hovering_plant(vehicle)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(0))
    ours, theirs = MavCodec(1, 200, vocabulary=(hm.ActuatorControls,)), MavCodec(1, 1)
    channels = ArmChannelMap(vehicle)
    hover = ControlOutput(np.full(plant.vehicle.rotors.count, plant.hover_command()), np.zeros(0))
    names = (
        "tick_mj_step_x4",
        "tick_plant_step",
        "tick_truth",
        "tick_sensors",
        "tick_encode",
        "tick_decode",
        "tick_actuate",
    )
    samples = {name: [] for name in names}
    clock = time.perf_counter
    m, d = reference.model, reference.data
    for k in range(max(1, ticks)):
        if k % (_RESTART_STEPS // 4) == 0:  # both stay in the hover state (the plant's sensor grid goes on)
            mujoco.mj_setState(m, d, snapshot, spec)
            mujoco.mj_setState(plant.model, plant.data, snapshot, spec)
            plant.state_changed()
            plant.truth()  # the loop's step always follows a readout
        t0 = clock()
        for _ in range(4):
            mujoco.mj_step(m, d)
        t1 = clock()
        plant.step(4)
        t2 = clock()
        truth = plant.truth()
        t3 = clock()
        frame = sensors.sample(truth)
        t4 = clock()
        encode_sensor_frames(ours, frame)
        t5 = clock()
        reply = theirs.encode_value(actuator_controls(truth.time_us, hover, True))
        t6 = clock()
        controls = ours.decode(reply)[0]
        t7 = clock()
        plant.set_rotor_commands(channels.rotor_commands(controls.controls, controls.armed))
        t8 = clock()
        for name, a, b in zip(names, (t0, t1, t2, t3, t4, t6, t7), (t1, t2, t3, t4, t5, t7, t8)):
            samples[name].append(b - a)
    what = {
        "tick_mj_step_x4": "4 bare mj_step (hover)",
        "tick_plant_step": "Plant.step(4) after a readout",
        "tick_truth": "Plant.truth (same-instant mj_forward + frames)",
        "tick_sensors": "SensorSuite.sample",
        "tick_encode": "HIL_SENSOR (+ HIL_GPS) frame",
        "tick_decode": "HIL_ACTUATOR_CONTROLS decoded",
        "tick_actuate": "motor channels onto the rotors",
    }
    return [
        Figure(name, what[name] + ", median wall per tick", float(np.median(samples[name])) * 1e6, "us")
        for name in names
    ]


class _HoverClient:
    """A tiny MAVSDK-free ground station for the benchmark (its own thread, wall clock): on the API
    port 14540+N it shortens EKF2_REQ_GPS_H (PARAM_SET), arms (400) and takes off (22) with
    retries until ACKed (each step sent as soon as the last is ACKed; arming again if the vehicle
    auto-disarmed first), then sets :attr:`hovering` once the HEARTBEAT reports Hold after the
    take-off (the navigator switches to Hold at MIS_TAKEOFF_ALT). Every wait has a deadline."""

    def __init__(self, instance: int, deadline_s: float) -> None:
        import threading

        self.instance = instance
        self.deadline_s = deadline_s
        self.hovering = threading.Event()
        self.stop = threading.Event()
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="bench-hover-client", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self.stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        from atdm_sitl.autopilot.px4_modes import FlightMode
        from atdm_sitl.mavlink.codec import MavCodec, mavlink

        codec = MavCodec(255, 190)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 14540 + self.instance))
        sock.settimeout(0.2)
        end = time.monotonic() + self.deadline_s
        peer = None
        stage = "param"  # param -> arm -> takeoff -> climb
        last_send = 0.0
        sysid = self.instance + 1
        try:
            while not self.stop.is_set() and time.monotonic() < end and not self.hovering.is_set():
                try:
                    data, peer = sock.recvfrom(65535)
                    msgs = codec.decode(data)
                except TimeoutError:
                    msgs = []
                previous = stage
                for m in msgs:
                    kind = m.get_type()
                    if kind == "PARAM_VALUE" and stage == "param":
                        stage = "arm"
                    elif kind == "COMMAND_ACK" and m.result == mavlink.MAV_RESULT_ACCEPTED:
                        if stage == "arm" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                            stage = "takeoff"
                        elif stage == "takeoff" and m.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                            stage = "climb"
                    elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                        if stage in ("takeoff", "climb") and not armed:
                            stage = "arm"  # auto-disarmed (COM_DISARM_PRFLT) before the take-off: again
                        elif stage == "climb" and m.custom_mode == FlightMode.HOLD.custom_mode:
                            self.hovering.set()
                now = time.monotonic()
                # The session runs many times faster than the wall: a step waits for no retry
                # interval, or the preflight auto-disarm (10 s of sim time) fires between the arm
                # and the take-off.
                if peer is None or stage == "climb" or (stage == previous and now - last_send < 0.5):
                    continue
                last_send = now
                if stage == "param":  # GPS checks held 2 s instead of 10 before the origin is set
                    msg = mavlink.MAVLink_param_set_message(
                        sysid, 1, b"EKF2_REQ_GPS_H", 2.0, mavlink.MAV_PARAM_TYPE_REAL32
                    )
                elif stage == "arm":  # refused (with a reason) until the estimator has converged
                    msg = mavlink.MAVLink_command_long_message(
                        sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                    )
                else:
                    nan = float("nan")
                    msg = mavlink.MAVLink_command_long_message(
                        sysid, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, nan, 0, 0, nan, nan, nan, nan
                    )
                sock.sendto(codec.encode(msg), peer)
            if not self.hovering.is_set() and not self.stop.is_set():
                self.error = f"no hover within {self.deadline_s:g} s (stage {stage})"
        finally:
            sock.close()


def sitl_embedded(vehicle, sim_s: float, instance: int) -> Figure:
    """The whole SITL (plant process + embedded autopilot process, lockstep, real sockets) in a
    HOVER: a tiny ground station arms and takes off through the ground link; from the moment the
    autopilot reports Hold, ``sim_s`` of simulated hover are timed on the simulation thread (sim
    seconds per wall second). Bare ``mj_step`` is timed in the same call, and the ratio (full SITL
    wall per sim second / bare physics wall per sim second) goes into the figure's text.

    The GPS starts converged (eph 0.8 m) so the session reaches the hover after ~15 s of sim time
    instead of ~40 s; the hover itself is what any session flies."""
    from atdm_sitl.sensors.gps import GpsConfig
    from atdm_sitl.sensors.suite import SensorsConfig
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    # Bare physics in the benchmark's flight state (hovering, no contacts), as the other rows.
    reference, snapshot = _hovering_plant(vehicle)
    steps = max(200, int(min(sim_s, 5.0) * 1000))
    bare_wall_per_sim = _bare_steps_wall(reference, snapshot, steps)[0] / (steps * 1e-3)

    marks: dict[str, tuple[float, float]] = {}
    client = _HoverClient(instance, deadline_s=120.0)

    class HoverTimer:
        """The session observer that times ``sim_s`` of hover and then ends the session."""

        def on_tick(self, plant) -> None:
            if not client.hovering.is_set():
                return
            now = (plant.time_s, time.perf_counter())
            if "start" not in marks:
                marks["start"] = now
            elif "end" not in marks and now[0] - marks["start"][0] >= sim_s:
                marks["end"] = now

        def should_stop(self) -> bool:
            return "end" in marks or client.error is not None

    sensors = SensorsConfig(gps=GpsConfig(eph_initial_m=0.8, epv_initial_m=1.2))
    client.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            options = RunOptions(
                autopilot="embedded", out_dir=Path(tmp), instance=instance, duration_s=150.0 + sim_s, sensors=sensors
            )
            with Session(options, vehicle, observers=[HoverTimer()]) as session:
                summary = session.run()
    finally:
        client.close()
    if "end" not in marks:
        why = client.error or f"ended by {summary.ended_by}"
        return Figure(
            "sitl_embedded", f"full SITL hover, embedded autopilot ({why})", float("nan"), "x real time", 20.0, "min"
        )
    (s0, w0), (s1, w1) = marks["start"], marks["end"]
    rtf = (s1 - s0) / max(1e-9, w1 - w0)
    return Figure(
        "sitl_embedded",
        f"full SITL, embedded autopilot process, lockstep, {s1 - s0:.0f} s hover "
        f"({1.0 / rtf / bare_wall_per_sim:.1f}x the wall of bare mj_step, {1.0 / bare_wall_per_sim:.0f}x "
        f"real time, in the same run)",
        rtf,
        "x real time",
        20.0,
        "min",
    )


def wc1_figures(vehicle, duration_s: float, sweep: bool) -> list[Figure]:
    from atdm_sitl.studies import wc1

    options = wc1.Wc1Options(duration_s=duration_s)
    t = time.perf_counter()
    wc1.run_wc1(vehicle, options)
    out = [Figure("wc1_both_arms", f"WC1, both arms, {duration_s:g} s", time.perf_counter() - t, "s wall", 2.0, "max")]
    if sweep:
        t = time.perf_counter()
        wc1.run_sweep(vehicle, options)
        out.append(
            Figure("wc1_sweep", f"WC1 sweep, {duration_s:g} s each", time.perf_counter() - t, "s wall", 30.0, "max")
        )
    return out


def can_figures(vehicle, n: int, mj_step_us: float) -> list[Figure]:
    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.innfos_commands import Mode
    from atdm_sitl.can.rig import ActuatorRig
    from atdm_sitl.can.simbus import SimCanBus

    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    medium = rig.network["can0"]
    host = SimCanBus(medium=medium, node_name="bench-host")
    try:
        medium.advance = None  # self-clocked: bus + driver + device, no physics
        drv = InnfosDriver(host)
        drv.configure(1, Mode.POSITION)
        t = time.perf_counter()
        for _ in range(n):
            drv.read_cvp(1)
        round_trip_us = (time.perf_counter() - t) / n * 1e6
    finally:
        host.shutdown()
        rig.close()
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    try:
        t = time.perf_counter()
        for _ in range(n):
            rig.step()
        step_us = (time.perf_counter() - t) / n * 1e6
    finally:
        rig.close()
    return [
        Figure("can_round_trip", "INNFOS CVP read round trip (driver + bus + device)", round_trip_us, "us wall"),
        Figure(
            "can_devices_step", "rig step: buses + 5 devices, idle, per 1 ms", step_us, "us wall", mj_step_us, "max"
        ),
    ]


def recording_overhead(vehicle, sim_s: float) -> Figure:
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.recording.recorder import FlightRecorder, RecordTarget

    steps = max(20, int(sim_s * 1000))
    plant = Plant(vehicle, fix_uav=True)
    plant.set_rotor_commands(np.full(6, plant.hover_command()))
    cpu = time.process_time()
    plant.step(steps)
    plain = time.process_time() - cpu
    with tempfile.TemporaryDirectory() as tmp:
        plant = Plant(vehicle, fix_uav=True)
        plant.set_rotor_commands(np.full(6, plant.hover_command()))
        cpu = time.process_time()
        rec = FlightRecorder(plant, RecordTarget(path=Path(tmp) / "bench.rrd"))
        for _ in range(steps):
            plant.step()
            rec.sample(plant)
        rec.close()
        recorded = time.process_time() - cpu
    return Figure(
        "recording_overhead",
        "FlightRecorder CPU over the plant's (open + samples + close)",
        (recorded / max(plain, 1e-9) - 1) * 100,
        "% CPU",
    )


def grasp_figures(instance: int) -> list[Figure]:
    """One aerial-grasp flight (bench/bench_grasp.py): its speed, and each process's share of the wall."""
    from bench.bench_grasp import TARGET_X_REAL_TIME, describe, fly_grasp

    with tempfile.TemporaryDirectory() as tmp:
        t = fly_grasp(instance, Path(tmp) / "grasp")
    shares = {
        "grasp_cpu_simulator": ("the simulator process (plant, CAN rig, HIL server)", t.simulator_cpu_s),
        "grasp_cpu_autopilot": ("the embedded autopilot process", t.autopilot_cpu_s),
        "grasp_cpu_mission": ("the mission script (MAVSDK, CAN and TTL drivers, IK)", t.mission_cpu_s),
    }
    return [
        Figure(
            "grasp_session",
            f"aerial grasp flight: {describe(t)}",
            t.x_real_time,
            "x real time",
            TARGET_X_REAL_TIME,
            "min",
        ),
        *(
            Figure(name, f"grasp flight: CPU of {what} per wall second", cpu / t.wall_s, "cores")
            for name, (what, cpu) in shares.items()
        ),
    ]


def run_all(vehicle, *, quick: bool = False, instance: int = 90, sweep: bool = True, grasp: bool = True) -> BenchReport:
    """Every measurement, one after the other in this process (and its children). ``grasp``: fly the
    aerial grasp too (a whole mission, minutes of wall time even with ``quick``)."""
    info = machine()
    sim_s = 0.2 if quick else 20.0
    mj, plant, bare_per_sim, _ = physics(vehicle, sim_s)
    figures = [mj, plant]
    figures += hil_echo(vehicle, sim_s, bare_per_sim)
    figures.append(lockstep_floor(vehicle, sim_s))
    figures += bridge_parts(vehicle, 50 if quick else 5000)
    figures.append(sitl_embedded(vehicle, 1.0 if quick else 60.0, instance))
    figures += wc1_figures(vehicle, 0.5 if quick else 20.0, sweep=sweep)
    figures += can_figures(vehicle, 50 if quick else 5000, bare_per_sim * 1e3)  # us per 1 ms step
    figures.append(recording_overhead(vehicle, sim_s))
    from bench import bench_campaign

    figures += bench_campaign.figures(instance, quick=quick)
    if grasp:
        figures += grasp_figures(instance)
    return BenchReport(info, tuple(figures))
