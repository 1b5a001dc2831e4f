# Build: the release binary, with dependencies cached in their own layer.
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
# The build's CPU level (x86-64-v3 on x86-64; the file says why).
COPY .cargo ./.cargo
# Cargo wants every [[bench]] file of the manifest to exist: one empty
# main per bench named there, so a new bench needs no change here.
RUN mkdir -p src benches && echo 'fn main() {}' > src/main.rs && touch src/lib.rs \
    && for b in $(grep -A1 '^\[\[bench\]\]' Cargo.toml | sed -n 's/^name = "\(.*\)"/\1/p'); do \
         echo 'fn main() {}' > "benches/$b.rs"; done \
    && cargo build --release --locked && rm -rf src benches
COPY src ./src
COPY benches ./benches
COPY migrations ./migrations
# The web page is embedded in the binary at build time.
COPY web ./web
COPY openapi.yaml ./
RUN touch src/main.rs src/lib.rs && cargo build --release --locked --bin motiondb

# Run: a slim image with the binary, a non-root user and a data volume.
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --create-home motiondb \
    && mkdir -p /data && chown motiondb /data
COPY --from=build /src/target/release/motiondb /usr/local/bin/motiondb
USER motiondb
ENV MOTIONDB_ADDR=0.0.0.0:8080 MOTIONDB_DATA_DIR=/data
VOLUME ["/data"]
EXPOSE 8080
ENTRYPOINT ["motiondb"]
CMD ["serve"]
