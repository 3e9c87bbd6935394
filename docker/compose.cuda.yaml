# CUDA variant: the sampler (and the map-trainer) from the CUDA image with a GPU reservation.
#   docker compose -f docker/compose.yaml -f docker/compose.cuda.yaml up --build
services:
  sampler:
    image: pdmp:cuda
    build:
      context: ..
      dockerfile: docker/Dockerfile.cuda
    command: ["serve", "sampler", "--device", "cuda", "--batch", "4096"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  map-trainer:
    image: pdmp:cuda
    build:
      context: ..
      dockerfile: docker/Dockerfile.cuda
    command: ["serve", "map-trainer", "--device", "auto"]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
