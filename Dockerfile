# ACV trainer: the simulator service (HTTP/WebSocket on 8000, viser 3D view on 8081).
#   docker build -t acv-trainer .
#   docker run --rm -p 127.0.0.1:8000:8000 -p 127.0.0.1:8081:8081 -v acv-data:/data acv-trainer
# Without a Docker engine (the development machines), as root: scripts/build-image builds it from a
# Debian base made with mmdebstrap (BASE=localhost/<suite>-base) with buildah, and
# scripts/image-smoke runs the service in it (buildah run; podman run fails there): see the README.
# BASE: any image with python3 and its venv module (default the public python:3.11-slim); the
# service is installed in a venv (/opt/venv), not with the system pip, which Debian refuses (PEP 668).
# pip's settings for the build (index, certificate authority) may come in as the build secrets
# "pipconf" (a pip.conf) and "pipca" (a CA bundle, referred to from it as /run/secrets/pipca);
# scripts/build-image passes the host's. Secrets are not stored in the image or its history.
# Without them pip uses PyPI. A constraints.txt at the top of the checkout, if there is one,
# constrains the install.
# Inside the container the service binds 0.0.0.0, so the viser 3D view is reachable by anybody
# who can reach port 8081 (viser has no authentication); publish the ports on 127.0.0.1 as above
# or behind a proxy that authenticates.
# The service runs as the non-root user acv (uid 10001) and keeps its data in /data; its settings
# are ACV_* environment variables (ACV_PORT, ACV_TRAINEE_TOKEN, ACV_INSTRUCTOR_TOKEN, ...).
# The physics process asks for a higher CPU priority (niceness -10); as the non-root user here it
# is not granted and keeps its priority (the server prints a note): on a busy host, run the
# service as a user with CAP_SYS_NICE for the best tick timing (docs/benchmarks.md, service-load).
ARG BASE=python:3.11-slim
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

RUN useradd --create-home --uid 10001 --user-group acv \
    && mkdir -p /data /opt/acv/numba-cache && chown acv:acv /data /opt/acv/numba-cache \
    && python3 -m venv /opt/venv
WORKDIR /opt/acv

# The dependencies first, from pyproject.toml alone, so that a change to the code (or the README)
# reuses this layer (buildah bud --layers, docker build): the list is read with tomllib (Python
# 3.11 or later). constraints.tx[t] matches constraints.txt when the checkout has one, else nothing.
# EXTRAS: the optional dependencies also installed (comma list of pyproject's extras); by default
# "cluster" (distributed), so that the same image runs a Dask scheduler and its workers
# (compose.yaml); the service imports it only with ACV_DASK_SCHEDULER.
ARG EXTRAS=cluster
COPY pyproject.toml constraints.tx[t] ./
RUN --mount=type=secret,id=pipconf --mount=type=secret,id=pipca \
    if [ -f /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi; \
    if [ -f constraints.txt ]; then set -- -c constraints.txt; fi; \
    python -c "import os, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
extras = [e for e in os.environ.get('EXTRAS', '').split(',') if e]; \
print(*p['dependencies'], *[d for e in extras for d in p['optional-dependencies'][e]], sep='\n')" \
        > /tmp/requirements.txt \
    && pip install "$@" -r /tmp/requirements.txt && rm /tmp/requirements.txt
# Then the README's install step, pip install -e . (from the checkout, so static/ is found).
COPY README.md ./
COPY sim ./sim
COPY ident ./ident
COPY app ./app
COPY static ./static
RUN --mount=type=secret,id=pipconf --mount=type=secret,id=pipca \
    if [ -f /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi; \
    if [ -f constraints.txt ]; then set -- -c constraints.txt; fi; \
    pip install "$@" --no-deps -e .
# The pages are plain files, read from here (not part of the Python package).
ENV ACV_STATIC_DIR=/opt/acv/static ACV_HOST=0.0.0.0 ACV_PORT=8000 ACV_VISER_PORT=8081 ACV_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/opt/acv/numba-cache ACV_IDENT_CACHE=/opt/acv/numba-cache/ident

USER acv
# Compile the EKF's numba kernel now, as the user that runs the service, into a cache directory
# it may write (numba skips a cache directory it cannot write, and would compile again on the
# first identification); the image ships the cache.  Also the default model's code
# (ident.compiled: the generated model code, compiled per structure and constants).
RUN python -m ident.ekf_kernel && python -m ident.compiled
VOLUME ["/data"]
EXPOSE 8000 8081
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/api/health' % os.environ.get('ACV_PORT', '8000'))"
CMD ["acv-server"]
