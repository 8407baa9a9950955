"""dsg-env: dynamic 3D scene graphs for embodied agents in changing indoor scenes.

The layers (imports point down): geometry -> graph -> sim -> data -> perception -> splat -> mapping
-> change -> relations -> eval -> pipeline -> envs. See ``DESIGN.md`` of the project.
"""

__version__ = "0.1.0"
