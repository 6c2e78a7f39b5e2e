"""Pieces shared by the tests' scripted OpenAI-compatible servers (stdlib http.server on 127.0.0.1)."""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class Handler(BaseHTTPRequestHandler):
    """Keep-alive JSON handler base: quiet logs; `request_json()` -> (body, stage name)."""

    protocol_version = "HTTP/1.1"

    def log_message(self, *a):
        pass

    served_models = ("test-vlm",)

    def do_GET(self):
        """GET /v1/models: the model list the client probes before a run."""
        if self.path.rstrip("/").endswith("/models"):
            payload = json.dumps({"object": "list", "data": [{"id": m, "object": "model"}
                                                             for m in self.served_models]}).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
        else:
            payload = b'{"error": {"message": "not found"}}'
            self.send_response(404)
        self.send_header("Content-Length", str(len(payload)))
        self.end_headers()
        self.wfile.write(payload)

    def request_json(self) -> tuple[dict, str]:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        return body, body["response_format"]["json_schema"]["name"]


def completion(text: str) -> dict:
    """A chat.completion response body whose one choice says `text`."""
    return {"id": "cmpl-test", "object": "chat.completion", "created": 0, "model": "test-vlm",
            "choices": [{"index": 0, "finish_reason": "stop", "logprobs": None,
                         "message": {"role": "assistant", "content": text}}],
            "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}


def send(handler, status: int, text: str) -> None:
    """Reply to a request: the completion (200) or an OpenAI-style error body, with a short retry-after."""
    payload = json.dumps(completion(text) if status == 200 else {"error": {"message": text}}).encode()
    try:
        handler.send_response(status)
        handler.send_header("Content-Type", "application/json")
        handler.send_header("Content-Length", str(len(payload)))
        if status != 200:
            handler.send_header("retry-after-ms", "5")
        handler.end_headers()
        handler.wfile.write(payload)
    except (BrokenPipeError, ConnectionResetError):   # the client gave up (timeout test)
        pass


def serve(handler_cls) -> tuple[ThreadingHTTPServer, str]:
    """Start a threading server for handler_cls on a free loopback port: (server, base URL .../v1)."""
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler_cls)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}/v1"
