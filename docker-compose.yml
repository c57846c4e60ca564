# Production-shaped dfactory: PostgreSQL, Redis, the API, a Celery worker, two fleet shards and
# a 3D viewer.
# Set DFACTORY_SECRET_KEY, POSTGRES_PASSWORD and REDIS_PASSWORD in the environment or an .env
# file first. Every long-running service restarts when it dies (unless stopped by hand).
x-dfactory-env: &dfactory-env
  DFACTORY_ENVIRONMENT: production
  DFACTORY_DATABASE_URL: postgresql+psycopg://dfactory:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/dfactory
  DFACTORY_REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD}@redis:6379/0
  DFACTORY_STORAGE_DIR: /data
  DFACTORY_SECRET_KEY: ${DFACTORY_SECRET_KEY:?set DFACTORY_SECRET_KEY}
  DFACTORY_FLEET_ROBOTS: "50"
  MUJOCO_GL: egl

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_USER: dfactory
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: dfactory
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dfactory -d dfactory"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7
    restart: unless-stopped
    environment:
      REDIS_PASSWORD: ${REDIS_PASSWORD:?set REDIS_PASSWORD}
    # The password comes from the environment, so it is in neither the image nor the file.
    command:
      - sh
      - -c
      - exec redis-server --appendonly yes --appendfsync everysec --requirepass "$$REDIS_PASSWORD"
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "REDISCLI_AUTH=\"$$REDIS_PASSWORD\" redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 20

  migrate:
    build: .
    # Runs once; retried only if it fails (the database may still be starting).
    restart: on-failure
    command: ["migrate"]
    environment: *dfactory-env
    depends_on:
      postgres: { condition: service_healthy }

  api:
    build: .
    restart: unless-stopped
    command: ["api", "--host", "0.0.0.0", "--port", "8000"]
    environment: *dfactory-env
    ports:
      - "8000:8000"
    volumes:
      - episodes:/data
    depends_on:
      migrate: { condition: service_completed_successfully }
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://localhost:8000/api/health"]
      interval: 10s
      timeout: 5s
      retries: 12

  worker:
    build: .
    restart: unless-stopped
    command: ["worker", "--concurrency", "2"]
    environment: *dfactory-env
    volumes:
      - episodes:/data
    depends_on:
      migrate: { condition: service_completed_successfully }
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD-SHELL", "celery -A workers.celery_app inspect ping -d dfactory@$$HOSTNAME -t 5"]
      interval: 30s
      timeout: 10s
      retries: 3

  fleet-0:
    build: .
    restart: unless-stopped
    command: ["fleet", "--robots", "50", "--shard", "0"]
    environment: *dfactory-env
    volumes:
      - episodes:/data
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "dfactory", "fleet-check", "--shard", "0"]
      interval: 10s
      timeout: 5s
      retries: 3

  fleet-1:
    build: .
    restart: unless-stopped
    command: ["fleet", "--robots", "50", "--shard", "1"]
    environment: *dfactory-env
    volumes:
      - episodes:/data
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "dfactory", "fleet-check", "--shard", "1"]
      interval: 10s
      timeout: 5s
      retries: 3

  # 3D views (viser). Not published: browsers reach it only through the API's relay, which
  # checks their session and signs a ticket the viewer verifies.
  viewer:
    build: .
    restart: unless-stopped
    command: ["viewer", "--host", "0.0.0.0", "--port", "8100", "--url", "ws://viewer:8100"]
    environment: *dfactory-env
    depends_on:
      redis: { condition: service_healthy }
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://localhost:8100/"]
      interval: 10s
      timeout: 5s
      retries: 3

volumes:
  postgres-data:
  redis-data:
  episodes:
