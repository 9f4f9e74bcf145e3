# A Dask scheduler, two Dask workers and the service, all from the project's image (Dockerfile;
# scripts/build-image makes localhost/acv-trainer with buildah, or `docker build -t
# localhost/acv-trainer .`): identification jobs of the service run on the workers
# (ACV_DASK_SCHEDULER), and the studies can use the same scheduler from the host
# (python -m bench.study_consistency --scheduler tcp://127.0.0.1:8786).  README, "Scaling out".
#
#   ACV_TRAINEE_TOKEN=... ACV_INSTRUCTOR_TOKEN=... docker compose up -d
#   docker compose up -d --scale worker=4        # more workers
#   docker compose down
#
# Ports are published on 127.0.0.1 only: the scheduler accepts any client that reaches it (it
# runs what it is sent), and the viser 3D view has no authentication.  Workers on other
# machines join with `dask worker tcp://<this host>:8786` (the project installed there with
# pip install -e '.[cluster]'); open the port to them on a private network only.
name: acv-cluster

x-acv: &acv
  image: ${ACV_IMAGE:-localhost/acv-trainer}
  restart: unless-stopped

services:
  scheduler:
    <<: *acv
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    ports: ["127.0.0.1:8786:8786"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 2)"]
      interval: 10s
      timeout: 5s

  worker:
    <<: *acv
    # one thread per worker process: an identification is CPU-bound Python and numpy (one BLAS
    # thread, the nanny's default), so a worker per core
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--no-dashboard",
              "--local-directory", "/tmp/dask-worker"]
    deploy:
      replicas: 2
    depends_on:
      scheduler:
        condition: service_healthy
    healthcheck:
      disable: true

  service:
    <<: *acv
    command: ["acv-server"]
    environment:
      ACV_DASK_SCHEDULER: tcp://scheduler:8786
      ACV_TRAINEE_TOKEN: ${ACV_TRAINEE_TOKEN:?set ACV_TRAINEE_TOKEN (at least 8 characters)}
      ACV_INSTRUCTOR_TOKEN: ${ACV_INSTRUCTOR_TOKEN:?set ACV_INSTRUCTOR_TOKEN (at least 8 characters)}
    ports: ["127.0.0.1:8000:8000", "127.0.0.1:8081:8081"]
    volumes: ["acv-data:/data"]
    depends_on:
      scheduler:
        condition: service_healthy

volumes:
  acv-data:
