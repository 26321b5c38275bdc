"""A client of ``hrapr serve`` (standard library only).

>>> import hrapr
>>> c = hrapr.Client("http://127.0.0.1:8080")          # doctest: +SKIP
>>> a = c.localize(open("frame.png", "rb").read())       # doctest: +SKIP
>>> a["position"], a["similarity"], a["reliable"]        # doctest: +SKIP

Poses follow HR-APR's convention: ``position`` is the camera centre in world coordinates,
``quaternion`` (w, x, y, z) the camera-to-world rotation. An error answer raises
:class:`ServiceError` with its HTTP status and the server's message.
"""

import json
import struct
import urllib.error
import urllib.parse
import urllib.request
import zlib

__all__ = ["Client", "ServiceError", "encode_png"]


class ServiceError(Exception):
    """An error answer of the service: ``status`` (HTTP) and ``message`` (its ``error``)."""

    def __init__(self, status, message, retry_after=None):
        super().__init__(f"HTTP {status}: {message}")
        self.status = status
        self.message = message
        self.retry_after = retry_after


def encode_png(image):
    """An ``[H, W, 3]`` (or ``[H, W]``) uint8 array as PNG bytes (no compression tuning)."""
    import numpy as np

    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"image: expected uint8 pixels, got {a.dtype}")
    if a.ndim == 2:
        colour = 0
    elif a.ndim == 3 and a.shape[2] == 3:
        colour = 2
    else:
        raise ValueError(f"image: expected [H, W, 3] or [H, W], got shape {a.shape}")
    h, w = a.shape[:2]
    rows = np.ascontiguousarray(a).reshape(h, -1)
    raw = b"".join(b"\x00" + rows[y].tobytes() for y in range(h))

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def _media_type(data):
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    raise ValueError("image: the bytes are neither a PNG nor a JPEG")


class Client:
    """Talks to one ``hrapr serve`` at ``url`` (e.g. ``http://127.0.0.1:8080``)."""

    def __init__(self, url, timeout=60.0):
        self.url = url.rstrip("/")
        self.timeout = timeout

    def _request(self, method, path, body=None, content_type=None):
        req = urllib.request.Request(self.url + path, data=body, method=method)
        if content_type:
            req.add_header("Content-Type", content_type)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return r.read(), r.headers.get("Content-Type", "")
        except urllib.error.HTTPError as e:
            text = e.read().decode("utf-8", "replace")
            try:
                message = json.loads(text)["error"]
            except (ValueError, KeyError, TypeError):
                message = text
            raise ServiceError(e.code, message, e.headers.get("Retry-After")) from None

    def localize(self, image, refine=None):
        """Pose, S and reliability of one image: PNG/JPEG bytes or an ``[H, W, 3]`` uint8 array.

        ``refine``: ``None`` (none), ``"auto"`` (the server's schedule) or a number of steps.
        Returns the answer's dict: ``position``, ``quaternion``, ``similarity``, ``reliable``,
        ``refined`` (``position``, ``quaternion``, ``steps``) or ``None``, ``timings_ms``.
        """
        data = bytes(image) if isinstance(image, (bytes, bytearray, memoryview)) else encode_png(image)
        path = "/v1/localize"
        if refine is not None:
            path += "?" + urllib.parse.urlencode({"refine": str(refine)})
        body, _ = self._request("POST", path, data, _media_type(data))
        return json.loads(body)

    def score(self, position, embedding, quaternion=None):
        """S and reliability of poses and embeddings computed elsewhere.

        One query (``position`` [3], ``embedding`` [D]) gives a dict; a batch (``[N, 3]``,
        ``[N, D]``, optionally ``quaternion`` ``[N, 4]``) gives a list of dicts.
        """
        import numpy as np

        p = np.asarray(position, dtype=np.float64)
        e = np.asarray(embedding, dtype=np.float32)
        q = None if quaternion is None else np.asarray(quaternion, dtype=np.float64)
        if p.ndim == 1:
            query = {"position": p.tolist(), "embedding": e.tolist()}
            if q is not None:
                query["quaternion"] = q.tolist()
            payload = query
        else:
            if len(p) != len(e) or (q is not None and len(q) != len(p)):
                raise ValueError("position, embedding and quaternion need one row per query")
            payload = []
            for i in range(len(p)):
                query = {"position": p[i].tolist(), "embedding": e[i].tolist()}
                if q is not None:
                    query["quaternion"] = q[i].tolist()
                payload.append(query)
        body, _ = self._request("POST", "/v1/score", json.dumps(payload).encode(), "application/json")
        return json.loads(body)

    def health(self):
        """The server's ``/health`` answer."""
        body, _ = self._request("GET", "/health")
        return json.loads(body)

    def metrics(self):
        """The server's Prometheus metrics, as text."""
        body, _ = self._request("GET", "/metrics")
        return body.decode()
