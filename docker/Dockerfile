# One image for every fleet role; the role is the command. From the repository root:
#   docker build -f docker/Dockerfile -t fleet .
# Build arguments:
#   BASE    the base image: anything with python3 >= 3.11, its venv module and useradd (default
#           python:3.11-slim; a Debian bookworm made by debootstrap with python3 and
#           python3-venv works too: that is how the tests build it, with no image registry)
#   WHEELS  a directory of wheels inside the build context: when given, pip installs from it
#           alone (--no-index), for a build with no package index. Fill it with
#             pip download -d WHEELS . "setuptools>=68" wheel
#           (on a host whose Python is not the base's, add --only-binary=:all: --python-version
#           and --platform for the base, and list the dependencies instead of "."; the Docker
#           test does so: tests/system/dockerhelp.py, target_tags)
# fleet goes into a venv, /opt/venv: a Debian python3's own pip is "externally managed".
# `pip install .` without extras: no matplotlib (no role process needs it); numba comes as a
# dependency (fleet sim's fast engine), though no role process imports it.
# Two stages, so that neither the sources nor the wheels stay in a layer of the image.
ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ARG WHEELS=
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY agent ./agent
COPY world ./world
# Without WHEELS this copies pyproject.toml there, which nothing reads.
COPY ${WHEELS:-pyproject.toml} /wheels/
RUN set -eu; \
    python3 -m venv /opt/venv; \
    if [ -n "$WHEELS" ]; then \
      /opt/venv/bin/pip install --no-index --find-links /wheels .; \
    else \
      /opt/venv/bin/pip install .; \
    fi; \
    /opt/venv/bin/fleet --help > /dev/null

FROM ${BASE}
ENV VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1
COPY --from=build /opt/venv /opt/venv
WORKDIR /opt/fleet
COPY configs ./configs
RUN useradd --create-home --uid 10001 --user-group fleet
USER fleet
ENTRYPOINT ["fleet"]
CMD ["--help"]
