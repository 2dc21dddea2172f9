FROM python:3.11-slim
WORKDIR /opt/roomhear
# openssl: deploy/zenoh/make-certs.sh (compose's certs service)
RUN apt-get update && apt-get install -y --no-install-recommends openssl && rm -rf /var/lib/apt/lists/*
COPY . .
RUN pip install --no-cache-dir . && useradd --system roomhear
USER roomhear
ENTRYPOINT ["roomhear"]
