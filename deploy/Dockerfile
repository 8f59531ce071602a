# One image for every role of the compose stack: the Ray head, the Ray worker nodes and the
# trainer (the driver, `python -m a2cper_dist.launch`). Build from the repository root:
#
#   docker build -f deploy/Dockerfile -t a2cper-dist .
#
# With a registry and the internet (the default): python:3.11-slim, torch from PyTorch's CPU
# index, the rest from PyPI. Offline (see deploy/README.md): any Debian-like base with python3
# and python3-venv (BASE_IMAGE, e.g. one made by deploy/offline/base-image.sh) and every wheel
# from deploy/wheels/ (WHEELHOUSE=1, filled by deploy/offline/wheelhouse.sh).
#
# CPU-only torch; for a GPU image start from a CUDA base and take torch from the matching index.
ARG BASE_IMAGE=python:3.11-slim

# ---- build: three installs, each its own cached layer (torch, the requirements, the package)
FROM ${BASE_IMAGE} AS build
ARG WHEELHOUSE=
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/venv
COPY deploy/wheels/ /wheels/

# torch first, in a directory of its own (/opt/torch), since it is the big one and changes least.
# pyproject.toml caps torch at <=2.13.0, which 2.13.0+cpu satisfies. Its C++ tests and headers
# (145 MB) are of no use here.
RUN if [ -n "$WHEELHOUSE" ]; then \
      /opt/venv/bin/pip install --target /opt/torch --no-index --find-links /wheels torch==2.13.0; \
    else \
      /opt/venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu --target /opt/torch; \
    fi \
    && rm -rf /opt/torch/torch/test /opt/torch/torch/include \
    && /opt/venv/bin/python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" > /tmp/purelib \
    && echo /opt/torch > "$(cat /tmp/purelib)/torch.pth"

# The package's requirements (Ray and the rest) into the venv, with the optional groups named in
# EXTRAS (default tune: Ray Tune and Optuna, for `python -m a2cper_dist.tune --address` on the
# cluster; --build-arg EXTRAS= leaves them out, about 300 MB); only a change to pyproject.toml or
# EXTRAS re-installs them. An offline build's wheels must be fetched with the same EXTRAS.
ARG EXTRAS=tune
COPY pyproject.toml deploy/deps.py /src/
RUN /opt/venv/bin/python /src/deps.py /src/pyproject.toml --extras "$EXTRAS" > /tmp/requirements.txt \
    && if [ -n "$WHEELHOUSE" ]; then \
      /opt/venv/bin/pip install --no-index --find-links /wheels -r /tmp/requirements.txt; \
    else \
      /opt/venv/bin/pip install -r /tmp/requirements.txt; \
    fi

# The package itself, a regular (non-editable) install, in a directory of its own (/opt/a2cper).
COPY README.md /src/
COPY a2cper_dist/ /src/a2cper_dist/
RUN if [ -n "$WHEELHOUSE" ]; then \
      /opt/venv/bin/pip install --no-index --find-links /wheels --no-deps --target /opt/a2cper /src; \
    else \
      /opt/venv/bin/pip install --no-deps --target /opt/a2cper /src; \
    fi \
    && echo /opt/a2cper > "$(cat /tmp/purelib)/a2cper.pth"

# ---- the image: the three directories copied in the same order, so each keeps its own layer and
# neither the wheels nor pip's build leftovers come along.
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PATH=/opt/venv/bin:$PATH

# A non-root user that owns the run directory (compose mounts a named volume on /app/runs,
# which Docker seeds with this ownership).
RUN groupadd --gid 1000 a2cper \
    && useradd --uid 1000 --gid a2cper --create-home --shell /usr/sbin/nologin a2cper \
    && mkdir -p /app/runs \
    && chown a2cper:a2cper /app/runs

COPY --from=build /opt/torch /opt/torch
COPY --from=build /opt/venv /opt/venv
COPY --from=build /opt/a2cper /opt/a2cper

# configs/ stays in /app, because the launcher looks for configs/<env>.yaml under the working
# directory first.
WORKDIR /app
COPY configs/ configs/
COPY deploy/trainer-entrypoint.sh deploy/

USER a2cper

# The compose file gives each service its own command; this default just shows the flags.
CMD ["python", "-m", "a2cper_dist.launch", "--help"]
