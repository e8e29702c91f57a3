# The API keys file (`mrta serve --keys`): SHA-256 hashes of keys, never the keys. Make it with
#   mrta keys new --tenant NAME --file keys.toml        (prints the key once; repeat per client)
#   kubectl create secret generic mrta-keys --from-file=keys.toml --dry-run=client -o yaml | kubectl apply -f -
# Running replicas pick up a changed Secret without a restart (the kubelet updates the file).
# As shipped it holds no key, so every API request is refused with 401 until you add one.
apiVersion: v1
kind: Secret
metadata:
  name: mrta-keys
type: Opaque
stringData:
  keys.toml: |
    # no keys yet: `mrta keys new --tenant NAME --file keys.toml`
