"""The pinn service: PINN inverse-kinematics models, their training, registry and serving.

The model families, one package each (no transport; `family` says what both implement):
- `planar`: the paper's planar 2R arm (`PinnIK`, `train`, `HybridSolver`, the paper's plots);
- `spatial`: any serial URDF arm (`SpatialPinn` and its local mode, `train_spatial`,
  `SpatialSolver`, the compiled single-pose passes, `Pose` requests).

Shared by both: `family` (the kinds, and the protocol models and solvers follow), `checkpoint`
(weights on disk: safetensors, sha256, shapes), `figures` (training plots as PNG).

The service around them: `registry` (models on disk, which model each robot serves), `serving`
(the loaded solvers), `ik_requests` (one IK request to its answer), `jobs` (the training queue)
and `job_worker` (the child process that trains), `fleet` (a model for every described robot),
`lease`, `config`; on the bus `node`, with `node_ik` (the IK queryables) and `node_verbs` (the
registry's and the jobs'); the edge: `cli`, `__main__`.

torch comes in with the families (and the registry, which loads them): the node imports them once
it starts, the CLI per command, so that importing the node or the CLI does not. perception
imports torch too, for its CNN locator (and trains it in this service's job worker).
"""
