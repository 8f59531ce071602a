# One image for every role of the compose stack: the Ray head, the Ray worker nodes and the
# trainer (the driver, `python -m a2cper_dist.launch`). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t a2cper-dist .
#
# CPU-only torch; for a GPU image start from a CUDA base and take torch from the matching index.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# torch first, from the CPU index, in its own layer: it is the big one and changes least.
# pyproject.toml caps torch at <=2.13.0, which 2.13.0+cpu satisfies, so `pip install .` keeps it.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

# A non-root user that owns the run directory (compose mounts a named volume on /app/runs,
# which Docker seeds with this ownership).
RUN groupadd --gid 1000 a2cper \
    && useradd --uid 1000 --gid a2cper --create-home --shell /usr/sbin/nologin a2cper

WORKDIR /app

COPY pyproject.toml README.md ./
COPY a2cper_dist/ a2cper_dist/
COPY configs/ configs/

# A regular (non-editable) install; the build leftovers go, configs/ stays in /app because the
# launcher looks for configs/<env>.yaml under the working directory first.
RUN pip install . \
    && rm -rf build a2cper_dist.egg-info \
    && mkdir -p /app/runs \
    && chown a2cper:a2cper /app/runs

USER a2cper

# The compose file gives each service its own command; this default just shows the flags.
CMD ["python", "-m", "a2cper_dist.launch", "--help"]
