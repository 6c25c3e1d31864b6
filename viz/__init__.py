"""Watching episodes: a Rerun recording of what the agent senses, believes and plans
(``viz.recording``), and a video of its camera beside a top-down view (``viz.video``).

``pz``'s library code never imports this package; the commands that record (``bench.episode``,
``bench.tables --reconstruction``, ``pz.sim demo``) load it only when asked to (``--rerun``).
"""
