FROM python:3.11-slim
WORKDIR /opt/roomhear
COPY . .
RUN pip install --no-cache-dir . && useradd --system roomhear
USER roomhear
ENTRYPOINT ["roomhear"]
