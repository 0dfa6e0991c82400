"""The example's plant: a rigid body with three reaction wheels on its axes and a rate gyro.

Deliberately small (the point of the example is the flight software and its board, not the
dynamics): Euler's equations without the gyroscopic term, one explicit step per tick; a wheel
motor's torque is gain x voltage on the wheel, the body gets the opposite
(docs/flatsat.md, "The wheel voltages: gain, limit and sign").
"""

from __future__ import annotations

from blacklion import Router
from blacklion.sim.v1.spacecraft_pb2 import RateMeasurement, Vector3, WheelVoltageCommand

DEFAULTS = {"inertia_kg_m2": [10.0, 12.0, 8.0], "omega0_rad_s": [0.05, -0.03, 0.02],
            "gain_n_m_v": 0.002, "voltage": "fc.voltage"}  # fmt: skip


class Body(Router):
    def initialize(self, ctx):
        p = {**DEFAULTS, **ctx.config}
        self.inertia, self.gain = p["inertia_kg_m2"], p["gain_n_m_v"]
        self.omega = list(p["omega0_rad_s"])
        self.volts = [0.0, 0.0, 0.0]
        self.voltage_name = p["voltage"]
        self.out = f"{ctx.name}.gyro"
        self.provides = {self.out: RateMeasurement}
        self.wants = {self.voltage_name: WheelVoltageCommand}

    def route_out(self, t_ns):
        w = Vector3(x=self.omega[0], y=self.omega[1], z=self.omega[2])
        return {self.out: RateMeasurement(time_tag_ns=t_ns, valid=True, omega_pn_p_rad_s=w)}

    def route_in(self, name, msg, meta):
        self.volts = list(msg.voltage_v)

    def step(self, t_ns, dt_ns):
        dt = dt_ns / 1e9
        for i in range(3):  # the wheels' motor torque acts on the body with the opposite sign
            self.omega[i] += -self.gain * self.volts[i] / self.inertia[i] * dt
