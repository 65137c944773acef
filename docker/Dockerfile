# abs-hil: one image for both sides of the rig. docker/compose.yaml runs the ECU
# and the plant as two containers on the host's vcan0 (network_mode: host).
# The host must first: modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0
# Build from the repository root: docker build -f docker/Dockerfile -t abs-hil .
FROM python:3.11-slim-bookworm

WORKDIR /opt/abs-hil
COPY pyproject.toml README.md ./
COPY abs_common ./abs_common
COPY ecu ./ecu
COPY plant_sim ./plant_sim
COPY abs_hil ./abs_hil
COPY dbc ./dbc
COPY scenarios ./scenarios

# The README's install step (plotting extras included, for abs-hil run --plot).
# DL3013: this installs the project itself; its dependencies' ranges are in pyproject.toml.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[plot]"

# Raw CAN sockets need no privilege: run as nobody.
USER 65534:65534
WORKDIR /tmp
ENTRYPOINT ["abs-hil"]
CMD ["--help"]
