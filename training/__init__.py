"""facemotion training (torch): face data, S2D-Dec and Motion3DGAN. Never imported by the runtime."""
