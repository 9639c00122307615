"""A user FMU to put under the terrain: a ball (point mass) falling onto the ground.

Built with pythonfmu by examples/ball_on_terrain_ssp.py. Inputs: the ground force F_g (N).
Outputs: the contact point's state in the terrain FMU's terms (foot_x, foot_y, foot_vy).
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class BallSlave(Fmi2Slave):
    author = "deformable-hopper example"
    description = "A falling ball, integrated with semi-implicit Euler substeps"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "ball"
        self.mass, self.g, self.y0, self.substeps = 1.0, 9.81, 0.5, 20
        self.F_g = 0.0
        self.foot_x, self.foot_y, self.foot_vy = 0.0, self.y0, 0.0
        for name, desc in (("mass", "ball mass, kg"), ("g", "gravity, m/s2"), ("y0", "release height, m")):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        description=desc))
        self.register_variable(Real("F_g", causality=Fmi2Causality.input, description="ground force, N"))
        for name, desc in (("foot_x", "position, m"), ("foot_y", "height of the ball's bottom, m"),
                           ("foot_vy", "vertical velocity, m/s")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, description=desc))

    def exit_initialization_mode(self):
        self.foot_y, self.foot_vy = self.y0, 0.0

    def do_step(self, current_time, step_size):
        h = step_size / self.substeps
        for _ in range(self.substeps):
            self.foot_vy += (max(self.F_g, 0.0) / self.mass - self.g) * h
            self.foot_y += self.foot_vy * h
        return True
