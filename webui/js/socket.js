// The tutor WebSocket (/api/teleop/ws, docs/protocol.md) with reconnects and typed handlers.

export class TutorSocket {
  constructor() {
    this.handlers = new Map();
    this.ws = null;
    this.closedByUs = false;
    this.retryMs = 500;
  }

  on(type, handler) {
    if (!this.handlers.has(type)) this.handlers.set(type, []);
    this.handlers.get(type).push(handler);
    return this;
  }

  emit(type, message) {
    for (const handler of this.handlers.get(type) || []) handler(message);
  }

  connect() {
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    const ws = new WebSocket(`${scheme}://${location.host}/api/teleop/ws`);
    this.ws = ws;
    ws.onopen = () => { this.retryMs = 500; this.emit('open', {}); };
    ws.onmessage = (event) => {
      const message = JSON.parse(event.data);
      this.emit(message.type, message);
      this.emit('*', message);
    };
    ws.onclose = (event) => {
      this.emit('close', { code: event.code, reason: event.reason });
      if (this.closedByUs || event.code === 4401 || event.code === 4403) return;
      setTimeout(() => this.connect(), this.retryMs);
      this.retryMs = Math.min(this.retryMs * 2, 5000);
    };
    return this;
  }

  get open() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  send(message) {
    if (!this.open) return false;
    this.ws.send(JSON.stringify(message));
    return true;
  }

  close() {
    this.closedByUs = true;
    if (this.ws) this.ws.close();
  }
}
