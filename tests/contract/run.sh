#!/usr/bin/env bash
# Contract test: Schemathesis (PyPI, pinned) runs openapi.yaml against a live `mrta serve`
# with an API key, every check on but the one tests/contract/schemathesis.toml explains, a
# fixed seed and bounded examples. Exit status: Schemathesis's (0: no failure).
#   tests/contract/run.sh [MRTA_BINARY]
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${1:-target/debug/mrta}
venv=.contract-venv
if [ ! -f "$venv/.installed" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q schemathesis==4.32.5
    touch "$venv/.installed"
fi
work=$(mktemp -d)
trap 'kill "${pid:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
key=$("$bin" keys new --tenant contract --file "$work/keys.toml" | tail -n 1)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# watch streams end after a second, as a client would reconnect (Schemathesis reads a stream
# until it ends)
printf '[limits]\nwatch_lifetime_s = 1\n' >"$work/config.toml"
"$bin" serve --config "$work/config.toml" --http "127.0.0.1:$port" --grpc 127.0.0.1:0 --store memory --keys "$work/keys.toml" \
    --maps-dir maps --models-dir models >"$work/server.log" 2>&1 &
pid=$!
for _ in $(seq 100); do
    curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break
    sleep 0.2
done
"$venv/bin/schemathesis" --config-file tests/contract/schemathesis.toml run openapi.yaml \
    --url "http://127.0.0.1:$port" -H "Authorization: Bearer $key" --no-color \
    || { status=$?; echo "--- server log"; tail -n 40 "$work/server.log"; exit $status; }
