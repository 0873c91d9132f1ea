# The distributed stack: PostgreSQL, Redis (Celery broker), MinIO (S3 object store) and the VRobotix services,
# each configured only through its VRX_* settings. Secrets come from the environment (an .env file beside this
# one): VRX_ADMIN_TOKEN, VRX_SERVICE_TOKEN (random, 24+ characters), POSTGRES_PASSWORD, MINIO_ROOT_USER, MINIO_ROOT_PASSWORD.
#   docker compose -f infra/compose.yaml up --scale sim-worker=4 --scale replay-worker=2
name: vrobotix

x-image: &image
  build: {context: .., dockerfile: infra/Dockerfile}
  image: vrobotix:latest
  restart: unless-stopped

x-s3: &s3
  AWS_ENDPOINT_URL: http://minio:9000
  AWS_ACCESS_KEY_ID: ${MINIO_ROOT_USER:?set MINIO_ROOT_USER}
  AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD}
  AWS_REGION: us-east-1

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: vrx
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: vrobotix
    volumes: [postgres:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "vrx"], interval: 5s, retries: 10}

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes: [redis:/data]
    healthcheck: {test: ["CMD", "redis-cli", "ping"], interval: 5s, retries: 10}

  minio:
    image: minio/minio:latest
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:?set MINIO_ROOT_USER}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD}
    volumes: [minio:/data]
    healthcheck: {test: ["CMD", "mc", "ready", "local"], interval: 5s, retries: 10}

  minio-bucket:
    image: minio/mc:latest
    depends_on: {minio: {condition: service_healthy}}
    entrypoint: ["sh", "-c", "mc alias set s3 http://minio:9000 $$MINIO_ROOT_USER $$MINIO_ROOT_PASSWORD && mc mb -p s3/vrobotix"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:?set MINIO_ROOT_USER}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set MINIO_ROOT_PASSWORD}

  api:
    <<: *image
    command: ["python", "-m", "vrx_api"]
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_healthy}
      minio-bucket: {condition: service_completed_successfully}
    environment:
      <<: *s3
      VRX_API_DATABASE_URL: postgresql+psycopg://vrx:${POSTGRES_PASSWORD}@postgres:5432/vrobotix
      VRX_API_STORE_URL: s3://vrobotix
      VRX_API_BROKER_URL: redis://redis:6379/0
      VRX_API_ADMIN_TOKEN: ${VRX_ADMIN_TOKEN:?set VRX_ADMIN_TOKEN}
      VRX_API_SERVICE_TOKEN: ${VRX_SERVICE_TOKEN:?set VRX_SERVICE_TOKEN}
      VRX_API_HOST: 0.0.0.0
      VRX_API_PORT: "8000"
    ports: ["8000:8000"]
    healthcheck: {test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:8000/readyz').raise_for_status()"], interval: 10s, retries: 10}

  session:
    <<: *image
    command: ["python", "-m", "vrx_session"]
    depends_on: {api: {condition: service_healthy}}
    environment:
      VRX_SESSION_HOST: 0.0.0.0
      VRX_SESSION_PORT: "8765"
      VRX_SESSION_ZENOH_LISTEN: tcp/0.0.0.0:7447
      VRX_SESSION_AUTH_URL: http://api:8000
      VRX_SESSION_AUTH_SERVICE_TOKEN: ${VRX_SERVICE_TOKEN:?set VRX_SERVICE_TOKEN}
      VRX_SESSION_DATA_DIR: /data/session
    volumes: [session:/data/session]
    ports: ["8765:8765"]

  sim-worker:
    <<: *image
    command: ["python", "-m", "vrx_sim.worker"]
    depends_on: [session]
    stop_grace_period: 90s  # SIGTERM drains: running episodes finish and upload
    # The tick thread runs real-time where the host allows it (cgroup v2, or cgroup v1 with --cpu-rt-runtime);
    # refused, the worker logs why and ticks under the fair scheduler (vrx_sim.worker.cpu).
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 99
    # /healthz (the tick loop runs), /readyz (takes sessions) and Prometheus /metrics (vrx_sim.worker.observe)
    healthcheck: {test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:9102/healthz').raise_for_status()"], interval: 10s, retries: 6}
    environment:
      <<: *s3
      VRX_WORKER_METRICS_HOST: 0.0.0.0
      VRX_WORKER_METRICS_PORT: "9102"
      VRX_WORKER_REALTIME_PRIORITY: "10"
      VRX_ZENOH_MODE: peer
      VRX_ZENOH_CONNECT: tcp/session:7447
      VRX_SIM_DATA_DIR: /data
      VRX_SIM_STORE_URL: s3://vrobotix
      VRX_WORKER_PRELOAD: panda/push,panda/place,panda/stack
      VRX_WORKER_API_URL: http://api:8000
      VRX_WORKER_SERVICE_TOKEN: ${VRX_SERVICE_TOKEN:?set VRX_SERVICE_TOKEN}

  replay-worker:
    <<: *image
    command: ["python", "-m", "vrx_replay", "--concurrency", "1"]
    depends_on: [api]
    environment:
      <<: *s3
      VRX_REPLAY_BROKER_URL: redis://redis:6379/0
      VRX_REPLAY_STORE_URL: s3://vrobotix
      VRX_REPLAY_API_URL: http://api:8000
      VRX_REPLAY_SERVICE_TOKEN: ${VRX_SERVICE_TOKEN:?set VRX_SERVICE_TOKEN}
      VRX_REPLAY_DATA_DIR: /data
      VRX_REPLAY_VISIBILITY_TIMEOUT_S: "7200"

volumes:
  postgres:
  redis:
  minio:
  session:
