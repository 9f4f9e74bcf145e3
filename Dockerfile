# ACV trainer: the simulator service (HTTP/WebSocket on 8000, viser 3D view on 8081).
#   docker build -t acv-trainer .
#   docker run --rm -p 127.0.0.1:8000:8000 -p 127.0.0.1:8081:8081 -v acv-data:/data acv-trainer
# Inside the container the service binds 0.0.0.0, so the viser 3D view is reachable by anybody
# who can reach port 8081 (viser has no authentication); publish the ports on 127.0.0.1 as above
# or behind a proxy that authenticates.
# The physics process asks for a higher CPU priority (niceness -10); as the non-root user here it
# is not granted and keeps its priority (the server prints a note): on a busy host, run the
# service as a user with CAP_SYS_NICE for the best tick timing (docs/benchmarks.md, service-load).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

RUN useradd --create-home --uid 10001 acv && mkdir -p /data && chown acv:acv /data
WORKDIR /opt/acv

# The same install step as the README: pip install -e . (from the checkout, so static/ is found)
COPY pyproject.toml README.md ./
COPY sim ./sim
COPY ident ./ident
COPY app ./app
COPY static ./static
RUN pip install -e .
# Compile the EKF's numba kernel now, so its cache (ident/__pycache__) ships in the image
RUN python -m ident.ekf_kernel
# The pages are plain files, read from here (not part of the Python package).
ENV ACV_STATIC_DIR=/opt/acv/static

USER acv
VOLUME ["/data"]
EXPOSE 8000 8081
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"
CMD ["acv-server", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8081", "--data-dir", "/data"]
