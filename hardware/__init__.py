"""The hardware adapter: the safe serial link from the laptop to the dSPACE MicroAutoBox (MABx).

- :mod:`hardware.protocol` - the wire codec (``PROTOCOL.md`` is its specification);
- :mod:`hardware.transport` - pyserial ports (device, pty path, ``loop://``);
- :mod:`hardware.calibration` - joystick calibration (TOML) and limits;
- :mod:`hardware.link` - command shaping, the command stream, arming, e-stop on signals;
- :mod:`hardware.mabx_sim` - the receiving side, behind a pty (``atls mabx-sim``);
- :mod:`hardware.replay` - ``atls replay`` of recorded episodes (:mod:`atls_gym.record`);
- :mod:`hardware.nmea`, :mod:`hardware.apriltag`, :mod:`hardware.drive` - sensors and ``atls drive``;
- :mod:`hardware.mcap_log` - the MCAP log of every frame and state change;
- :mod:`hardware.testing` - a simulated MABx on a real pty with an injected clock, for tests.

Planning logic does not live here (DESIGN.md section 1): agents come from ``mpc_agent`` or ``rl_agents``.
"""
