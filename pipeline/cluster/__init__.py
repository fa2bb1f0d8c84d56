"""The cluster: ``runtime`` (Ray start-up, the workers' environment, Ray's storage filesystem),
``submit`` (``dasp submit``: a job to a Ray cluster) and ``kinds`` (the registry of job kinds)."""
