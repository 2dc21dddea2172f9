# The simulated robot as containers (`docker compose -f deploy/compose.yaml up`):
# a router, the sim world, three drivers on the sim backends and the planner.
x-roomhear: &roomhear
  build: { context: .., dockerfile: deploy/Dockerfile }
  image: roomhear:latest
  restart: on-failure
  depends_on: [router]

services:
  router:
    <<: *roomhear
    depends_on: []
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
  sim:
    <<: *roomhear
    command: ["world", "--robot", "rh1", "--connect", "tcp/router:7447",
              "--world", '{"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "seed": 1}']
  base:
    <<: *roomhear
    command: ["driver", "base", "--rig", "deploy/rigs/sim.toml", "--connect", "tcp/router:7447"]
  arms:
    <<: *roomhear
    command: ["driver", "arms", "--rig", "deploy/rigs/sim.toml", "--connect", "tcp/router:7447"]
  audio:
    <<: *roomhear
    command: ["driver", "audio", "--rig", "deploy/rigs/sim.toml", "--connect", "tcp/router:7447"]
  planner:
    <<: *roomhear
    command: ["planner", "--rig", "deploy/rigs/sim.toml", "--connect", "tcp/router:7447", "--db", "/tmp/map.sqlite"]
