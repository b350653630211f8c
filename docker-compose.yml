# A lab server: PostgreSQL, a Zenoh router for the robots, and hcbench.
# First the router's access control and credentials (one Zenoh user per robot, random passwords):
#   hcbench zenoh-router-config --robots robot-1,robot-2 --out deploy/zenoh \
#     --router-dir /etc/hcbench-zenoh --robot-connect tcp/LAB-ADDRESS:7447
# then
#   HCBENCH_SECRET_KEY=$(python3 -c 'import secrets; print(secrets.token_urlsafe(48))') \
#   HCBENCH_ZENOH_PASSWORD=$(cat deploy/zenoh/server.password) \
#   POSTGRES_PASSWORD=... docker compose up -d
# Each robot connects with deploy/zenoh/robots/{id}.password (or robots/{id}.json5).
# The web app and the Zenoh router are published on the host's loopback only; put a reverse
# proxy (HTTPS) in front to reach them from the lab network.
services:
  db:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_DB: hcbench
      POSTGRES_USER: hcbench
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U hcbench -d hcbench"]
      interval: 5s
      timeout: 3s
      retries: 20

  zenoh:
    # The same Zenoh release as hcbench's zenoh-python (access control of liveliness tokens).
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    # The generated config: listens on tcp/0.0.0.0:7447, asks every session for its user and
    # password, and lets each robot use only its own keys. Multicast scouting stays off.
    command: ["-c", "/etc/hcbench-zenoh/router.json5", "--no-multicast-scouting"]
    volumes:
      - ./deploy/zenoh:/etc/hcbench-zenoh:ro
    ports:
      - "127.0.0.1:7447:7447"

  app:
    build: .
    restart: unless-stopped
    depends_on:
      db:
        condition: service_healthy
      zenoh:
        condition: service_started
    environment:
      HCBENCH_ENVIRONMENT: production
      HCBENCH_SECRET_KEY: ${HCBENCH_SECRET_KEY:?set HCBENCH_SECRET_KEY to a long random string}
      HCBENCH_DATABASE_URL: postgresql+psycopg://hcbench:${POSTGRES_PASSWORD}@db:5432/hcbench
      HCBENCH_ZENOH_MODE: client
      HCBENCH_ZENOH_CONNECT: tcp/zenoh:7447
      HCBENCH_ZENOH_LISTEN: ""
      HCBENCH_ZENOH_USERNAME: hcbench-server
      HCBENCH_ZENOH_PASSWORD: ${HCBENCH_ZENOH_PASSWORD:?set HCBENCH_ZENOH_PASSWORD to the content of deploy/zenoh/server.password (hcbench zenoh-router-config, see the top of this file)}
      # The app is meant to face the network through the HTTPS reverse proxy (README): its
      # cookies are Secure. Set HCBENCH_COOKIE_SECURE=false only to try it on plain HTTP.
      HCBENCH_COOKIE_SECURE: ${HCBENCH_COOKIE_SECURE:-true}
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - app-data:/srv/hcbench/var

volumes:
  db-data:
  app-data:
