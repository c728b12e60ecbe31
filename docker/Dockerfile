# One image for every fleet role; the role is the command.
#   docker build -f docker/Dockerfile -t fleet .
FROM python:3.11-slim
WORKDIR /opt/fleet
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY agent ./agent
COPY world ./world
COPY configs ./configs
RUN pip install --no-cache-dir . && useradd --create-home fleet
USER fleet
ENTRYPOINT ["fleet"]
CMD ["--help"]
