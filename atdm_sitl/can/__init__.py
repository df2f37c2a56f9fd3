"""The arm's actuator buses: codecs, a simulated CAN bus, device models, transports and host drivers.

Layers (one module per concept, the lower never imports the upper):

- :mod:`.innfos_commands` — the INNFOS command table; :mod:`.innfos_codec`, :mod:`.dynamixel_codec`,
  :mod:`.bitstuff` — pure: bytes <-> typed values.
- :mod:`.wire` — frames, nodes and error states on the simulated CAN bus; :mod:`.medium` — the
  medium itself (arbitration, timing, error confinement, stepped in simulation time);
  :mod:`.simbus` — its python-can handle ``can.Bus(interface="atdm_sim", ...)``; :mod:`.ttlbus` —
  the Dynamixel TTL bus.
- :mod:`.devices` — ``QddNe30`` and ``Xm430`` with a plant-independent ``step()``; :mod:`.nodes`
  put them on a bus.
- :mod:`.socketcand`, :mod:`.pty_bus`, :mod:`.isotp_gateway` — ways in from outside the process.
- :mod:`.drivers` (host side, would run against hardware), :mod:`.arm` (joint-space controller API,
  on the joint <-> capstan mapping of :mod:`atdm_sitl.arm.transmission`).
- :mod:`.bus_layout` — buses and devices from the vehicle file, and the bus-load report.
- :mod:`.rig` — every bus and device of the vehicle, the step order written once;
  :mod:`.plant_drive` — ``CanArmDrive``, the MuJoCo plant's arm drive backed by the rig;
  :mod:`.session` — ``CanSession``, what ``atdm-sitl run --can`` builds (transports, buses.json, log);
  :mod:`.serve` — the rig standalone on a stand-in load (``atdm-sitl can serve``).

Hot path: inside the medium a frame is a :class:`.wire.WireFrame` (python-can ``Message`` objects
only at the edges: a host handle's ``recv``, the logging taps, socketcand), its stuffed bit count is
computed once at submit, idle media and TTL lines skip their event loop, and the devices step in
scalar math (``bench/bench_can.py`` prints the cost per physics step against ``mj_step``).
"""
