# gtp on Postgres:  docker compose up --build   -> http://127.0.0.1:8000/docs
# Load the demo catalog once:  docker compose run --rm gtp gtp demo   (it migrates the database first)
# More queue workers (POST /parts?async=true, gtp ingest --workers):  docker compose up --scale worker=4
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: gtp
      POSTGRES_PASSWORD: gtp
      POSTGRES_DB: gtp
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U gtp -d gtp"]
      interval: 2s
      timeout: 5s
      retries: 30

  redis:
    image: redis:7
    # Append-only file: queued messages survive a broker restart (job state is in Postgres either way).
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 5s
      retries: 30

  gtp:
    build: .
    depends_on:
      db:
        condition: service_healthy
      redis:
        condition: service_healthy
    environment:
      GTP_DATABASE_URL: postgresql+psycopg://gtp:gtp@db:5432/gtp
      GTP_BROKER_URL: redis://redis:6379/0
      GTP_API_KEY: ${GTP_API_KEY:-}
      GTP_MAX_UPLOAD_BYTES: ${GTP_MAX_UPLOAD_BYTES:-50000000}
      GTP_MAX_FACES: ${GTP_MAX_FACES:-200000}
    # Migrate explicitly, then serve (serve would also migrate; doing it first makes failures obvious).
    command: ["sh", "-c", "gtp db upgrade && gtp serve --host 0.0.0.0 --port 8000"]
    ports:
      - "127.0.0.1:8000:8000"

  # Runs queued stores; scale it (`--scale worker=N`) or start `gtp worker` on other machines against
  # the same Postgres and Redis. Each applies pending migrations first (as `gtp serve` does); one that
  # loses a race with another migrating at the same moment exits and is restarted.
  worker:
    build: .
    depends_on:
      db:
        condition: service_healthy
      redis:
        condition: service_healthy
    environment:
      GTP_DATABASE_URL: postgresql+psycopg://gtp:gtp@db:5432/gtp
      GTP_BROKER_URL: redis://redis:6379/0
      GTP_MAX_FACES: ${GTP_MAX_FACES:-200000}
    command: ["gtp", "worker", "--concurrency", "1"]
    restart: on-failure

volumes:
  pgdata:
  redisdata:
