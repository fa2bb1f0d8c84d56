"""The quickstart (``make demo``): ``run`` (data, teacher, baseline and DASP, the table) and
``config`` (its settings, no torch)."""
