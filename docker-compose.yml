# ExAMPC on many machines: PostgreSQL for the store, a Dask cluster for the
# simulations, and as many workers as you like (docker compose up --scale worker=4).
# Set EXAMPC_API_TOKEN (the bearer token for writes) in the environment or a .env file.
# Validated by docker-compose 1.29 (Debian) in the tests: no top-level `name`.

x-exampc: &exampc
  image: exampc:latest
  build: .
  restart: unless-stopped
  environment: &exampc-env
    EXAMPC_DATABASE_URL: postgresql+psycopg://exampc:exampc@db:5432/exampc
    EXAMPC_DASK_ADDRESS: tcp://scheduler:8786
    EXAMPC_API_TOKEN: ${EXAMPC_API_TOKEN:?set EXAMPC_API_TOKEN, the bearer token for writes}
    OMP_NUM_THREADS: "1"

services:
  db:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: exampc
      POSTGRES_PASSWORD: exampc
      POSTGRES_DB: exampc
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "exampc", "-d", "exampc"]
      interval: 5s
      timeout: 3s
      retries: 10

  scheduler:
    <<: *exampc
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "8787:8787"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('localhost', 8786), 3)"]
      interval: 10s
      timeout: 5s
      retries: 5

  dask-worker:
    <<: *exampc
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "2"]
    depends_on:
      scheduler:
        condition: service_healthy

  api:
    <<: *exampc
    command: ["exampc", "api", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    ports:
      - "8000:8000"
    depends_on:
      db:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://localhost:8000/api/v1/health/ready', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 10

  worker:
    <<: *exampc
    command: ["exampc", "worker"]
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_healthy
      api:
        condition: service_healthy  # the API upgrades the schema first

  dashboard:
    <<: *exampc
    command: ["exampc", "dashboard", "--host", "0.0.0.0", "--port", "8050", "--api-url", "http://api:8000/api/v1"]
    ports:
      - "8050:8050"
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://localhost:8050/', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 10

volumes:
  db-data:
