"""The StackLens browser app (viser) and command line: wiring and views only.

Kept import-light: ``app.server`` (viser) is imported only by the commands that serve.
"""
