"""The pinn service: the PINN inverse-kinematics model, its training, registry and serving.

Core modules (no transport): `model` (PinnIK), `losses`, `datasets`, `training` (train),
`registry` (Registry), `solver` (HybridSolver), `plots`; the edge: `cli`, `__main__`; the Zenoh
side: `node`, `jobs`, `config`. Only this service imports torch.
"""
