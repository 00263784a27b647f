"""``paretochair report``: the paper's experiments reproduced by one command (issue #15).

The composition root's experiments module: it composes ``policies`` (NSGA2-LS, the
FSC evaluator, the selector), ``sim`` (the kernel, pymunk, the worlds) and ``daemon``
(the switching run through the daemon over the virtual CAN bus), so it lives under
``daemon/``. :func:`~.build.build_report` writes ``results.md``, its PNG figures and
``results.json`` (every experiment's evaluations, wall time, seeds and settings).
"""
