"""morphostyle.runtime: the streaming worker over ZeroMQ and its clients (docs/architecture.md).

``worker.Worker`` serves streams (``pipeline.StreamPipeline``: chunk and stream modes, continuous
root, crossfaded changes) with batched ``Stylizer`` forward passes; ``protocol.client.Client`` /
``protocol.client.AsyncClient`` talk to it; ``vmc``, ``record``, ``replay``, ``export``, ``bench`` and ``fuzz``
are the tools around it, and ``cli`` registers their commands. See ``docs/runtime.md``. This package
imports protocol, motion and model; nothing imports it but the command line.
"""
