"""Start, supervise and stop a PX4 v1.16 SITL binary flying the ATDM airframe.

How PX4 SITL boots (PX4 ``platforms/posix/src/px4/common/main.cpp`` and
``ROMFS/px4fmu_common/init.d-posix/rcS``)::

    px4 -d -i N -w WORKDIR -s etc/init.d-posix/rcS DATA_DIR

``-w`` changes into WORKDIR (created if missing); if ``WORKDIR/etc`` is not already a directory, PX4
symlinks it to DATA_DIR (normally ``build/px4_sitl_default/etc``, the ROMFS). rcS then takes the
airframe ``etc/init.d-posix/airframes/${PX4_SYS_AUTOSTART}_*`` (or the one named ``*_${PX4_SIM_MODEL}``),
then ``px4-rc.simulator``, which for a model that is neither SIH, Gazebo nor jMAVSim sources
``px4-rc.mavlinksim``: it sets SITL defaults (``EKF2_GPS_DELAY 10``, multi-EKF) and runs
``simulator_mavlink start -c $((4560 + px4_instance))``, the TCP client of our HIL server. The
estimator and controllers start after it.

To fly our airframe without modifying the user's PX4 tree, each run gets a **fresh working directory**
holding a private *copy* of the build's ``etc/`` (a few MB): ``firmware_cfg/airframes/*`` is added to
``etc/init.d-posix/airframes/`` and ``firmware_cfg/px4-rc.params`` (what our simulator needs, e.g. its
GPS delay) is appended to the copy's ``px4-rc.mavlinksim``, after PX4's simulator defaults and before
EKF2 starts, so our values win. Because ``WORKDIR/etc`` is then a real directory, PX4 leaves it alone.
Parameters (``parameters.bson``), logs and ``px4.log`` (its console) stay in the working directory.

PX4 runs in daemon mode (``-d``: no interactive pxh shell, which spins without a TTY) as a supervised
child (:mod:`atdm_sitl.process.supervisor`): in its own session, so a Ctrl-C at the terminal reaches us
and we shut it down in order (SIGINT, PX4's clean shutdown, then SIGTERM, then SIGKILL, each with a
deadline), and dying with us.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

from atdm_sitl.errors import UsageError
from atdm_sitl.process.supervisor import SupervisedChild

#: Our airframe's SYS_AUTOSTART id: 22000-22999 is PX4's range for custom airframes.
AIRFRAME_ID = 22071
SIM_MODEL = "atdm_hexa"
AIRFRAME_NAME = f"{AIRFRAME_ID}_{SIM_MODEL}"


def firmware_cfg_dir() -> Path:
    """The repository's ``firmware_cfg/`` (airframe, params, README)."""
    return Path(__file__).resolve().parents[2] / "firmware_cfg"


class Px4BinaryError(UsageError):
    """The given PX4 binary is missing or is not part of a PX4 SITL build."""


def px4_data_dir(px4_bin: Path) -> Path:
    """``build/px4_sitl_default/etc`` of ``build/px4_sitl_default/bin/px4``."""
    binary = Path(px4_bin)
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise Px4BinaryError(f"--px4-bin {binary}: not an executable file")
    etc = binary.resolve().parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise Px4BinaryError(
            f"--px4-bin {binary}: no PX4 SITL ROMFS at {etc} "
            "(expected build/px4_sitl_default/bin/px4 next to build/px4_sitl_default/etc)"
        )
    return etc


def prepare_workdir(px4_bin: Path, workdir: Path, firmware_dir: Path | None = None) -> Path:
    """Create ``workdir`` with a private ROMFS copy carrying the ATDM airframe; returns ``workdir/etc``."""
    firmware_dir = firmware_dir or firmware_cfg_dir()
    airframe = firmware_dir / "airframes" / AIRFRAME_NAME
    params = firmware_dir / "px4-rc.params"
    for f in (airframe, params):
        if not f.is_file():
            raise UsageError(f"missing PX4 configuration file {f}")
    data_dir = px4_data_dir(px4_bin)
    workdir.mkdir(parents=True, exist_ok=True)
    etc = workdir / "etc"
    if etc.exists():
        raise UsageError(f"{workdir} already holds a PX4 etc/; use a fresh --out directory")
    simulator_rc = data_dir / "init.d-posix" / "px4-rc.mavlinksim"
    if not simulator_rc.is_file():
        raise Px4BinaryError(f"{simulator_rc} is missing: PX4 v1.14 or newer (px4-rc.mavlinksim) is needed")
    shutil.copytree(data_dir, etc, symlinks=False)
    shutil.copy2(airframe, etc / "init.d-posix" / "airframes" / AIRFRAME_NAME)
    with open(etc / "init.d-posix" / "px4-rc.mavlinksim", "a", encoding="utf-8") as rc:
        rc.write(f"\n# ---- appended by atdm-sitl from {params} ----\n")
        rc.write(params.read_text(encoding="utf-8"))
    return etc


class Px4Process(SupervisedChild):
    """One PX4 SITL process; implements the session's flight-stack contract (start / poll / stop,
    :class:`atdm_sitl.sim.flight_stacks.Autopilot`)."""

    name = "px4"

    def __init__(
        self,
        px4_bin: Path,
        instance: int,
        workdir: Path,
        *,
        firmware_dir: Path | None = None,
        extra_env: dict[str, str] | None = None,
    ) -> None:
        self.px4_bin = Path(px4_bin)
        self.instance = instance
        self.workdir = Path(workdir)
        self.firmware_dir = firmware_dir
        self.extra_env = dict(extra_env or {})
        self.console_log = self.workdir / "px4.log"
        super().__init__("PX4")

    def command(self) -> list[str]:
        return [
            str(self.px4_bin.resolve()),
            "-d",
            "-i",
            str(self.instance),
            "-w",
            str(self.workdir.resolve()),
            "-s",
            "etc/init.d-posix/rcS",
            str((self.workdir / "etc").resolve()),
        ]

    def start(self, log: logging.Logger) -> None:
        prepare_workdir(self.px4_bin, self.workdir, self.firmware_dir)
        env = {**os.environ, "PX4_SYS_AUTOSTART": str(AIRFRAME_ID), "PX4_SIM_MODEL": SIM_MODEL, **self.extra_env}
        env.pop("PX4_SIMULATOR", None)  # sihsim/gz would replace simulator_mavlink
        cmd = self.command()
        log.info("starting PX4: %s (cwd %s, console %s)", " ".join(cmd), self.workdir, self.console_log)
        self._process.start(cmd, self.console_log, cwd=self.workdir, env=env)

    def flight_log(self) -> Path | None:
        """PX4's newest ULog: its logger writes ``log/YYYY-MM-DD/HH_MM_SS.ulg`` under the working
        directory (the names sort by time), complete once PX4 has stopped."""
        logs = sorted((self.workdir / "log").glob("*/*.ulg"))
        return logs[-1] if logs else None
