"""jaxal: apprenticeship learning in an incompatible feature space, as JAX-batched experiments.

A learner recovers an expert's task from demonstrations seen only in the expert's feature space: LSCDE learns
p(y|x) from paired samples, eq. (7) gives the demonstrations' feature expectation in the agent space, REIRL
estimates a reward, and value iteration (or DPG) turns it into a policy.
"""

__version__ = "0.1.0"
