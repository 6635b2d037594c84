# The hiermap services image: every stage (`hiermap service <stage>`), the router, the CLI.
# Build from the repo root:  docker build -f deploy/Dockerfile -t hiermap:0.1.0 .
# (deploy/docker-compose.yml does this with `build: {context: .., dockerfile: deploy/Dockerfile}`.)
FROM python:3.11-slim

# OpenCV's headless wheel still needs libGL-free glib; the wheels cover the rest (numpy, zenoh, ...)
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/hiermap
COPY pyproject.toml README.md ./
COPY hiermap ./hiermap
COPY schemas ./schemas
COPY services ./services
RUN pip install . && hiermap --version

# bundled recordings for the replay scenario; a volume can replace them (see docs/deploy.md)
COPY recordings /recordings

# unprivileged runtime user; journals live on a volume
RUN useradd --system --create-home --uid 10001 hiermap \
 && mkdir -p /var/lib/hiermap && chown hiermap /var/lib/hiermap
USER hiermap
VOLUME ["/var/lib/hiermap"]

ENTRYPOINT ["hiermap"]
CMD ["--help"]
