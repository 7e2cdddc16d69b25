# docker-compose.yml where no image registry can be reached (docs/docker.md): the one
# image that is not built from this repository, eclipse/zenoh, is swapped for the project's
# own embedded router (`uavris router`, the router `uavris up` runs), from the sim image.
# Nothing else changes; tests/test_compose_stack.py starts the stack this way:
#
#   podman-compose -f docker-compose.yml -f docker-compose.offline.yml up -d
#
# The embedded router has no REST plugin, so its healthcheck connects to its listener
# (`!override`: replace the list, not append to it, as podman-compose would). The sim image
# declares VOLUME /data, which the router does not use: a tmpfs there keeps podman from
# leaving an anonymous volume behind (podman-compose's `down -v` removes named ones only).

services:
  router:
    image: uavris-twin/sim:0.1.0
    command: ["uavris", "router", "--listen", "tcp/0.0.0.0:7447"]
    healthcheck:
      test: !override ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
    tmpfs: ["/data"]
