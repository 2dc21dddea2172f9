# The simulated robot as containers (`docker compose -f deploy/compose.yaml up`): a router with mutual
# TLS and access control, the sim world, three drivers on the sim backends and the planner, each
# connecting with a certificate of its own (made once into the `tls` volume by the `certs` service).
# Operators connect to tls/<host>:7447 with the operator certificate (ROOMHEAR_TLS_DIR, docs/reliability.md).
x-roomhear: &roomhear
  build: { context: .., dockerfile: deploy/Dockerfile }
  image: roomhear:latest
  restart: on-failure
  depends_on: [router]
  volumes: ["tls:/etc/roomhear/tls:ro"]

services:
  certs:
    <<: *roomhear
    restart: "no"
    depends_on: []
    user: root
    volumes: ["tls:/etc/roomhear/tls"]
    entrypoint: ["sh", "-c", "[ -f /etc/roomhear/tls/ca.pem ] || sh deploy/zenoh/make-certs.sh /etc/roomhear/tls; chown -R roomhear /etc/roomhear/tls"]
    command: []
  router:
    <<: *roomhear
    depends_on: { certs: { condition: service_completed_successfully } }
    command: ["router", "--config", "deploy/zenoh/router-tls-acl.json5"]
    ports: ["7447:7447"]
  sim:
    <<: *roomhear
    command: ["world", "--robot", "rh1", "--connect", "tls/router:7447", "--tls-dir", "/etc/roomhear/tls",
              "--world", '{"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "seed": 1}']
  base:
    <<: *roomhear
    command: ["driver", "base", "--rig", "deploy/rigs/sim-tls.toml"]
  arms:
    <<: *roomhear
    command: ["driver", "arms", "--rig", "deploy/rigs/sim-tls.toml"]
  audio:
    <<: *roomhear
    command: ["driver", "audio", "--rig", "deploy/rigs/sim-tls.toml"]
  planner:
    <<: *roomhear
    command: ["planner", "--rig", "deploy/rigs/sim-tls.toml", "--db", "/tmp/map.sqlite"]

volumes:
  tls: {}
