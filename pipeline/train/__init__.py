"""Training: ``driver`` (``train``: in process or on Ray Train, the run's description and
summary), ``loop`` (``run_loop``: one rank's steps), ``plan`` (what a run derives once), ``state``
(the nets, optimisers, schedules, game, EMA, step and best), ``stages`` (the stage policy as data),
``runner`` (what a rank asks of Ray, of the process or of a Tune trial), ``finalise`` (the final
checkpoint and the MLflow model) and ``progress`` (the console line)."""
