"""The typed contract both services and the clients share: records, manifests, sessions, controls and the
data-channel messages, as pydantic v2 models. The JSON Schemas in ``schemas/`` are generated from them."""
