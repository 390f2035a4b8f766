"""A fake Kubernetes API server and kubelet for testing the Kubernetes backend without a cluster.

`server.FakeApiServer` speaks the API over HTTP on loopback (the official
client talks to it unchanged); `kubelet.FakeKubelet` runs the pods it holds
as local processes and writes their statuses back.
"""
