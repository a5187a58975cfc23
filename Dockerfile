FROM python:3.11-slim

# libgl/libglib are not needed: gtp renders nothing. Embree ships inside the embreex wheel.
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY gtp ./gtp
COPY service ./service
COPY migrations ./migrations
RUN pip install --no-cache-dir -e .

ENV GTP_DATABASE_URL=sqlite:////data/gtp.db
EXPOSE 8000
# `gtp serve` applies pending migrations before it listens.
CMD ["gtp", "serve", "--host", "0.0.0.0", "--port", "8000"]
