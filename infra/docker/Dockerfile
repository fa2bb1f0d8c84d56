# The dasp image: the official Ray GPU image with the project installed.
# Every manifest in infra/ runs it (KubeRay head and workers, RayJobs, the cluster launcher,
# the docker-compose Ray head).
#
# Build from the repository root (this folder's Dockerfile.dockerignore keeps .venv, data and
# runs out of the build context):
#
#   docker build -f infra/docker/Dockerfile -t dasp:0.1.0 .
#   docker tag dasp:0.1.0 $REGISTRY/dasp:0.1.0 && docker push $REGISTRY/dasp:0.1.0
#
# A CPU-only variant for laptops and the docker-compose stack (same tag scheme, -cpu suffix):
#
#   docker build -f infra/docker/Dockerfile --build-arg RAY_IMAGE=rayproject/ray:2.61.0-py311-cpu \
#       -t dasp:0.1.0-cpu .
#
# The tag is the project version (pyproject.toml); tests/test_infra.py checks that every
# manifest's image is dasp:<that version>.
ARG RAY_IMAGE=rayproject/ray:2.61.0-py311-gpu
FROM ${RAY_IMAGE}

ARG DASP_VERSION=0.1.0
LABEL org.opencontainers.image.title="dasp" \
      org.opencontainers.image.version="${DASP_VERSION}" \
      org.opencontainers.image.description="DASP nighttime monocular depth: Ray Train/Tune/Data pipeline"

# The base image runs as user `ray` (uid 1000) with Python 3.11 in /home/ray/anaconda3.
WORKDIR /home/ray/dasp

# Dependencies first, so that code edits do not reinstall torch. pyproject.toml holds the
# pins (ray 2.61.0 matches the base image, so pip only adds the extras).
COPY --chown=ray:users pyproject.toml README.md ./
RUN mkdir -p dasp pipeline && touch dasp/__init__.py pipeline/__init__.py \
    && pip install --no-cache-dir . \
    && pip uninstall -y dasp

# The project itself, installed (not editable) so that `dasp` and the jobs run from any cwd.
# A job submitted with `dasp submit` uploads its own copy of the code as the working dir,
# which Ray puts first on PYTHONPATH: the image only has to carry the dependencies.
COPY --chown=ray:users dasp ./dasp
COPY --chown=ray:users pipeline ./pipeline
COPY --chown=ray:users jobs ./jobs
RUN pip install --no-cache-dir --no-deps . && python -c "import dasp, pipeline; print('dasp ok')"

ENV PYTHONUNBUFFERED=1
