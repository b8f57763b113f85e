# carina: the web step on Node (the review page's TypeScript checked and bundled into static/build/, three.js
# into static/vendor/), the binary on the Rust 1.95 image (it embeds static/, both included), run on slim Debian as a non-root user with data in a volume. ffmpeg reads the
# bronchoscope videos (as a subprocess). The same steps as scripts/demo.sh and .ci/run; no Docker engine runs
# where carina is developed, so keep them in step.
FROM node:20-bookworm-slim AS web
WORKDIR /src
COPY web/package.json web/package-lock.json web/build.mjs web/tsconfig.json web/eslint.config.mjs web/
COPY web/src web/src
COPY static static
RUN npm --prefix web ci --no-audit --no-fund && npm --prefix web run check && npm --prefix web run build

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
COPY --from=web /src/static/vendor static/vendor
COPY --from=web /src/static/build static/build
RUN cargo build --release --locked --bin carina

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl ffmpeg \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/carina --shell /usr/sbin/nologin carina \
 && mkdir -p /var/lib/carina \
 && chown carina:carina /var/lib/carina
COPY --from=build /src/target/release/carina /usr/local/bin/carina
USER carina
ENV CARINA_DATA_DIR=/var/lib/carina \
    CARINA_BIND=0.0.0.0:8080
VOLUME ["/var/lib/carina"]
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["carina"]
CMD ["serve"]
