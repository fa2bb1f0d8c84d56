"""Training: ``driver`` (``train``: in process or on Ray Train, the run's description and
summary), ``loop`` (the run's plan, a rank's train state, and ``run_loop``: one rank's steps),
``stages`` (the stage policy as data), ``runner`` (what a rank asks of Ray, of the process or of
a Tune trial), ``finalise`` (the final checkpoint and the MLflow model) and ``progress`` (the
console line)."""
