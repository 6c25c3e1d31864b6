"""Watching episodes: a Rerun recording of what the agent senses, believes and plans
(``viz.recording``), and a video of its camera beside a top-down view (``viz.video``).

``pz``'s library code never imports this package; the commands that record (``bench.episode``,
``bench.tables --reconstruction``, ``pz.sim demo``) load it only when asked to (``--rerun``).
"""

# one colour per thing drawn, RGB, shared by the recording and the video
AGENT = (40, 110, 220)
OBJECT_TRUE = (60, 180, 90)
OBJECT_ESTIMATE = (230, 80, 60)
FORECAST = (250, 170, 40)
PLAN = (255, 40, 200)
WAYPOINTS = (255, 140, 230)
