"""Models generated in code: articulated objects with ground-truth joints and parts, and bodies
that move on a prescribed path.

- ``urdf.py``: labelled primitive parts, links and joints, and the URDF text for them;
- ``articulated.py``: a URDF loaded into a world, with its ground truth (part centroids, joint axes);
- ``rail_block.py``: the seed-000 rig, a block sliding on two rods;
- ``cabinets.py``: a cabinet with a drawer or a door;
- ``kitchen.py``: kitchen units with several fronts (drawers, doors, flaps) and their handles;
- ``partnet.py``: PartNet-Mobility models (``mobility.urdf`` + OBJ meshes) and their joints' truth;
- ``moving.py``: bodies on prescribed paths (linear, rotation, waypoints), turntable, conveyor.
"""
