# GPU learner: `docker compose -f docker-compose.yml -f docker-compose.gpu.yml up --build`.
# Builds the image with libtorch's CUDA libraries (TORCH_FLAVOUR=cuda, about 4 GB more) and
# gives the learner one NVIDIA GPU (needs the NVIDIA Container Toolkit on the host).
services:
  # Both build the one image: both with the CUDA flavour, or the last one built would win.
  certs:
    build:
      args:
        TORCH_FLAVOUR: cuda
  replay-server:
    build:
      args:
        TORCH_FLAVOUR: cuda
  learner:
    command:
      - learner
      - --listen=0.0.0.0:50052
      - --replay-addr=https://replay-server:50051
      - --metrics-listen=0.0.0.0:9102
      - --run-dir=/runs/learner
      - --resume
      - --set=learner.device=cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
