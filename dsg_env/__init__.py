"""dsg-env: dynamic 3D scene graphs for embodied agents in changing indoor scenes.

The layers (imports point down; ``lint-imports`` checks the contract in ``pyproject.toml``):
geometry, io, config -> graph -> sim -> data -> perception -> splat -> viz -> mapping -> change -> relations
-> eval -> pipeline -> envs -> bench -> cli. See ``DESIGN.md`` of the project.
"""

__version__ = "0.1.0"
