"""3-D reconstruction of moving bodies seen by a static stereo camera (seed 001, Sec. 2.2).

``factor_graph`` (per-body sliding-window and global bundle adjustment), ``loop_closure``
(loop detection after a full turn), ``model`` (the fused model, its RMSE against a mesh, the
pose measured between two models) and ``registration`` (the point-cloud registration
baselines).
"""
