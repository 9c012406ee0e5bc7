"""The engine: Algorithm 1 over every batch axis as one compiled program (docs/design.md 2).

One role per module; callers import the module they need (``from jaxal.engine import batch``):

- ``plan``: what a batch runs (method rows, sweep points, stage settings) and where (keys, chunking, devices);
- ``repetition``: Algorithm 1 for one repetition, as small functions of a ``RepetitionSpec``;
- ``devices``: the devices the repetitions are sharded over and the XLA options of the compiled calls;
- ``chunks``: a jitted function compiled once per chunk shape and run chunk after chunk (the batch and forward RL);
- ``batch``: ``run_batch``, the batch's program over the repetition keys, and the results' layout;
- ``ahead``: ``CompileAhead``, batches compiled in the background for later runs, owned by their caller.

Nothing is imported here, so a domain can use ``jaxal.engine.chunks`` without loading the rest of the engine.
"""
