"""Package data, importable as ``mirrax_assets``: the robot description (``mirrax.toml``), the
worlds (``worlds/``), the message definitions (``msg/``) and the Zenoh
security profiles (``zenoh/``). Found with importlib.resources, so
an installed copy works as well as the checkout."""
