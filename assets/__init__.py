"""Package data, importable as ``mirrax_assets``: the robot description (``mirrax.toml``), the
worlds (``worlds/``) and the message definitions (``msg/``). Found with importlib.resources, so
an installed copy works as well as the checkout."""
