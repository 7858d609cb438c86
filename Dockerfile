# One image for every ExAMPC service: api, worker, dashboard, Dask scheduler and Dask workers.
FROM python:3.11-slim

RUN apt-get update \
    && apt-get install -y --no-install-recommends build-essential \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY exampc exampc
COPY cli cli
COPY config config
COPY store store
COPY workers workers
COPY backend backend
COPY dashboard dashboard
COPY migrations migrations
# Editable, so that Alembic finds migrations/ beside the code.
RUN pip install --no-cache-dir -e ".[all]"

ENV EXAMPC_DATA_DIR=/data \
    EXAMPC_CODEGEN_DIR=/data/codegen \
    OMP_NUM_THREADS=1
VOLUME /data
EXPOSE 8000 8050 8786
CMD ["exampc", "api", "--host", "0.0.0.0", "--port", "8000"]
