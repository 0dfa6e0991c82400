"""A mosaik 3 null simulator for bench/ring.py: one entity that outputs a 64-character value
each step and reads its inputs ``in0`` .. ``in{ins-1}``. Run by mosaik as a separate process:
``python _mosaik_sim.py HOST:PORT``."""

import mosaik_api_v3

MAX_INS = 64
META = {
    "api_version": "3.0",
    "type": "time-based",
    "models": {
        "Node": {
            "public": True,
            "params": ["ins"],
            "attrs": ["out"] + [f"in{i}" for i in range(MAX_INS)],
        }
    },
}


class NullSim(mosaik_api_v3.Simulator):
    def __init__(self):
        super().__init__(META)
        self.eid = None
        self.value = "x" * 64
        self.received = 0

    def init(self, sid, time_resolution=1.0, **kw):
        return self.meta

    def create(self, num, model, ins=0):
        self.eid = "node"
        return [{"eid": self.eid, "type": model}]

    def step(self, time, inputs, max_advance):
        for vals in inputs.get(self.eid, {}).values():
            self.received += len(vals)
        return time + 1

    def get_data(self, outputs):
        return {self.eid: {"out": self.value}}


if __name__ == "__main__":
    mosaik_api_v3.start_simulation(NullSim())
