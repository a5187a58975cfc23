# gtp on Postgres:  docker compose up --build   -> http://127.0.0.1:8000/docs
# Load the demo catalog once:  docker compose run --rm gtp gtp demo   (it migrates the database first)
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

  gtp:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      GTP_DATABASE_URL: postgresql+psycopg://gtp:gtp@db:5432/gtp
      GTP_API_KEY: ${GTP_API_KEY:-}
      GTP_MAX_UPLOAD_BYTES: ${GTP_MAX_UPLOAD_BYTES:-50000000}
      GTP_MAX_FACES: ${GTP_MAX_FACES:-200000}
    # Migrate explicitly, then serve (serve would also migrate; doing it first makes failures obvious).
    command: ["sh", "-c", "gtp db upgrade && gtp serve --host 0.0.0.0 --port 8000"]
    ports:
      - "127.0.0.1:8000:8000"

volumes:
  pgdata:
