FROM python:3.11-slim

# libgl/libglib are not needed: gtp draws in the browser (plotly.js), never on the server. Embree ships
# inside the embreex wheel.
WORKDIR /app
COPY pyproject.toml constraints.txt README.md LICENSE alembic.ini ./
COPY gtp ./gtp
COPY service ./service
COPY migrations ./migrations
# Editable, as `make setup` does: the migrations and alembic.ini are read from /app.
RUN pip install --no-cache-dir -c constraints.txt -e .
# Compile every numba piece (solver, bit count, box screen, rays, layout table) into the cache beside the modules.
RUN python -c "from gtp import compiled; compiled.warm_up()"

# A non-root user owns /data, where the default SQLite database lives; mount a volume there to keep it.
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin gtp \
    && mkdir -p /data && chown gtp:gtp /data
USER gtp
VOLUME ["/data"]
ENV GTP_DATABASE_URL=sqlite:////data/gtp.db
EXPOSE 8000
# `gtp serve` applies pending migrations before it listens; `gtp demo` and `gtp ingest` migrate first too.
CMD ["gtp", "serve", "--host", "0.0.0.0", "--port", "8000"]
