# Built-in profile "px4_default": PX4's own defaults (v1.16), nothing changed.
# Built-in profiles live in the package (daemon/profiles/*.yaml, one profile per file, named by
# the file) so an installed package finds them; a config file's `profiles:` section may extend
# or replace them. Keys are PX4 parameter names in PX4's units (see daemon/control/params.py).
description: PX4 defaults (v1.16)
