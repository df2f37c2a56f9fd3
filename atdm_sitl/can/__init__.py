"""The arm's actuator buses: codecs, a simulated CAN bus, device models, transports and host drivers.

Layers (one module per concept, the lower never imports the upper):

- :mod:`.innfos_codec`, :mod:`.dynamixel_codec`, :mod:`.bitstuff` — pure: bytes <-> typed values.
- :mod:`.simbus` — the simulated CAN medium (stepped in simulation time) and its python-can handle
  ``can.Bus(interface="atdm_sim", ...)``; :mod:`.ttlbus` — the Dynamixel TTL bus.
- :mod:`.devices` — ``QddNe30`` and ``Xm430`` with a plant-independent ``step()``; :mod:`.nodes`
  put them on a bus.
- :mod:`.socketcand`, :mod:`.pty_bus`, :mod:`.isotp_gateway` — ways in from outside the process.
- :mod:`.drivers` (host side, would run against hardware), :mod:`.transmission` (joint <-> capstan
  mapping, shared with the plant), :mod:`.arm` (joint-space controller API).
- :mod:`.bus_layout` — buses and devices from the vehicle file, and the bus-load report.
"""
