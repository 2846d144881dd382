# flowform services image: one image, one service per container (see compose.yaml).
# The base is Debian 12 made locally by .ci/containers.sh (debootstrap: no registry here).
# Build (what .ci/containers.sh runs; the build installs from PyPI, so host network, and the
# host's CA bundle mounted in case this machine's egress re-signs TLS):
#   podman build --network host --ulimit nofile=4096:8192 --ulimit nproc=4096:4096 \
#     -v /etc/ssl/certs/ca-certificates.crt:/etc/ssl/certs/ca-certificates.crt:ro \
#     -f Containerfile -t flowform:latest .
FROM localhost/flowform-base:bookworm
LABEL org.flowform.image=services

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
    PATH=/opt/venv/bin:$PATH
RUN python3 -m venv /opt/venv

WORKDIR /app
# Dependencies first (their own layer, kept while only the code changes).
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt
# The project itself; scenarios/ stays in /app so `scenarios/paper.yaml` resolves.
COPY flowform ./flowform
COPY protocol ./protocol
COPY services ./services
COPY flowform_rerun ./flowform_rerun
COPY flowform_cli ./flowform_cli
COPY scenarios ./scenarios
COPY README.md ./
RUN pip install --no-deps . && rm -rf build *.egg-info
# Compile the followers' kernels into the image (numba's cache, flowform/compiled.py), so that
# no container spends its first seconds compiling them.
RUN python -c "from flowform.follower_batch import warm_kernels; from flowform.scenario import load_scenario; \
warm_kernels(load_scenario('scenarios/paper.yaml'))"

# No default command: compose.yaml gives every service its own.
CMD ["python", "-m", "flowform_cli.main", "--help"]
