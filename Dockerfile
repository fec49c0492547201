# rsv-coverage mission service: REST + WebSocket API, dashboard and 3D view (/viser/) on 8000, runs in /data.
#
# It serves on 0.0.0.0 (every interface of the container), so it needs a key: `rsv serve` refuses to start on a
# non-loopback address without RSV_API_KEY (one line, exit 2). Run it as
#   docker run -e RSV_API_KEY="$(openssl rand -hex 24)" -e RSV_ALLOWED_HOSTS=fleet.example.org \
#              -p 8000:8000 -v rsv-runs:/data rsv-coverage
# RSV_ALLOWED_HOSTS: the names clients use to reach the service (the Host header; loopback names always pass);
# RSV_ALLOWED_ORIGINS: other web origins allowed to control runs (the dashboard's own origin always is).
# `--insecure` (no key) is for a private network you trust entirely; this image does not use it.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RSV_DATA_DIR=/data \
    RSV_STATIC_DIR=/app/web_static

WORKDIR /app

# Dependencies first (a layer that survives source edits), then the project itself.
COPY pyproject.toml README.md* ./
COPY rsv_engine ./rsv_engine
COPY server ./server
RUN pip install --no-compile . \
    && python -m rsv_engine.warmup  # fills numba's cache beside the installed modules (readable by the rsv user)
COPY web_static ./web_static

RUN useradd --system --uid 10001 --home-dir /app --shell /usr/sbin/nologin rsv \
    && mkdir -p /data \
    && chown rsv /data
USER rsv

VOLUME ["/data"]
# One port: viser binds loopback inside the container and is reached through the API (/viser/, same key).
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status != 200)"]

# Exec form: the server is PID 1 and gets SIGTERM itself, so the lifespan finishes every open log.
# No RSV_API_KEY here on purpose: the container refuses to start until one is given at `docker run`.
STOPSIGNAL SIGTERM
CMD ["rsv", "serve", "--host", "0.0.0.0"]
