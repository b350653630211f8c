# hcbench lab-server image: the app, its migrations, templates and static files.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /srv/hcbench

COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY analysis ./analysis
COPY hcbench_wire ./hcbench_wire
COPY hcbench_robot ./hcbench_robot
COPY migrations ./migrations
COPY templates ./templates
COPY static ./static
RUN pip install -e . && useradd --system --home /srv/hcbench hcbench && mkdir -p var && chown hcbench var
USER hcbench

EXPOSE 8000
# Migrate, make sure an admin exists (its password is printed once in the log), then serve.
# Inside the container the app binds all interfaces; compose publishes it on 127.0.0.1 only.
CMD ["sh", "-c", "hcbench setup && exec hcbench serve --host 0.0.0.0 --port 8000"]
