"""The simulated arm: PyBullet world, arm description, PID controller, camera, Zenoh node."""
