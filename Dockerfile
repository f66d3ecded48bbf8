# One image for every aerial-ibvs service (router, sim, detector, controller) and for the `ibvs`
# tools: `docker compose up` builds and runs it (see docker-compose.yml and docs/docker.md).
#   docker build -t aerial-ibvs .
#   docker run --rm aerial-ibvs --help
# No `# syntax=` line: BuildKit would pull a frontend image from a registry before anything else.

# The base: the official Python image. `make compose-test` passes a stand-in made from Debian's
# own packages where no container registry can be reached (deploy/standin_base.sh, docs/docker.md);
# everything below works on both (python, pip, apt-get, useradd).
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

# MUJOCO_GL: MuJoCo's offscreen rendering through EGL on the CPU (Mesa llvmpipe, no GPU, no
# display); it must be set before `import mujoco`. docker-compose.yml passes it on to the sim.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    MUJOCO_GL=egl

# Debian packages for offscreen rendering: the ONE list, also installed by `make setup` (.ci/run).
COPY deploy/apt-packages.txt /tmp/apt-packages.txt
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive xargs -r -a /tmp/apt-packages.txt \
      apt-get install -y --no-install-recommends \
 && rm -rf /var/lib/apt/lists/* /tmp/apt-packages.txt

WORKDIR /src
# Dependencies first, read from pyproject.toml (its exact pins: mujoco, eclipse-zenoh), so that a
# change of the project's code does not reinstall them.
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
      > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt
# The project itself (packages `schemas` and `services`, console script `ibvs`).
COPY schemas ./schemas
COPY services ./services
RUN pip install --no-deps . \
 && cd / && rm -rf /src
# Smoke test: the wheels import and MuJoCo renders offscreen with the packages above.
RUN python -c "import cv2, zenoh, mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); r = mujoco.Renderer(m, 8, 8); r.render(); r.close()"

COPY deploy/docker-entrypoint.sh /usr/local/bin/ibvs-entrypoint
RUN chmod 0755 /usr/local/bin/ibvs-entrypoint \
 && useradd --create-home --uid 1000 --user-group --shell /bin/sh ibvs \
 && ibvs --version

USER ibvs
WORKDIR /home/ibvs
# The zenoh router's port (the router service listens on tcp/0.0.0.0:7447).
EXPOSE 7447/tcp
ENTRYPOINT ["ibvs-entrypoint"]
CMD ["--help"]
