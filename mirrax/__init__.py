"""The ``mirrax`` command line: the one package that may import both the robot side
(``robot_agent``) and the operator side (``groundstation``).

Each subcommand is a module in :mod:`mirrax.commands`; :mod:`mirrax.cli` registers them.
"""
