"""Built-in gain profiles: one YAML file per profile, named by the file (read by daemon.config).

Shipped as package data so that an installed (non-editable) package finds them.
"""
