"""The robot agent: the 100 Hz loop, the simulated robot, and telemetry and commands over Zenoh."""
