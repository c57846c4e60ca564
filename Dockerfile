# One image for every dfactory process; docker-compose.yml picks the subcommand.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MUJOCO_GL=egl \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri curl \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# torch first and pinned to the CPU wheel index, so no CUDA build is pulled in.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY kit kit
COPY cli cli
COPY backend backend
COPY workers workers
COPY sim_fleet sim_fleet
COPY bots bots
COPY viewer viewer
COPY webui webui
COPY migrations migrations
RUN pip install --no-cache-dir . \
 && useradd --create-home --uid 1000 dfactory \
 && mkdir -p /data && chown dfactory /data

USER dfactory
ENV DFACTORY_STORAGE_DIR=/data
EXPOSE 8000
ENTRYPOINT ["dfactory"]
CMD ["api"]
