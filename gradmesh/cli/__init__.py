"""Command-line front end of gradmesh (installed as the ``gradmesh`` command)."""
