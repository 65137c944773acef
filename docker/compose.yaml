# The ECU and the plant as two containers on the host's vcan0.
#
# On the host first (once per boot):
#   sudo modprobe vcan
#   sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
# then, from the repository root:
#   docker compose -f docker/compose.yaml up --build --abort-on-container-exit
#
# network_mode: host puts both containers in the host's network namespace, where
# vcan0 lives. (For isolation instead, give each container one end of a vxcan
# pair: ip link add vxcan-ecu type vxcan peer name vxcan0 netns <pid>, and a
# can-gw rule between the host ends.)
services:
  ecu:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: abs-hil:latest
    network_mode: host
    command: ["ecu", "-i", "socketcan", "-c", "vcan0", "--clock", "lockstep",
              "--summary", "/out/ecu.json"]
    volumes:
      - ./out:/out
    stop_signal: SIGTERM
  plant:
    image: abs-hil:latest
    network_mode: host
    depends_on:
      - ecu
    command: ["plant", "paper", "-i", "socketcan", "-c", "vcan0", "--clock", "lockstep",
              "--trace", "/out/trace.npz", "--summary", "/out/plant.json"]
    volumes:
      - ./out:/out
