// One WebSocket session with a scene (protocol/src/stream.rs): hello, then the state the client
// wants (mode, output, view, lighting) as control messages; frames come back as binary messages and
// are acked as they are shown, so the server never queues more than its in-flight limit. A dropped
// connection reconnects with backoff and sends the whole state again.

import type { LightingTerm, ShLighting } from "../basis";
import {
  decodeFrame,
  encodeControl,
  PROTOCOL_VERSION,
  type ControlMessage,
  type FrameHeader,
  type BackdropSpec,
  type OutputSpec,
  type SceneInfo,
  type ServerMessage,
  type ViewSpec,
} from "../protocol";

export interface SessionEvents {
  welcome(scene: SceneInfo): void;
  frame(header: FrameHeader, image: Blob, receivedAt: number): Promise<void> | void;
  /// A server error; `about` is the kind of control message it answers (`set_view`, …), when known.
  error(code: string, message: string, seq: number | null, about: string | null): void;
  status(state: "connecting" | "open" | "closed", detail: string): void;
}

export class Session {
  private socket: WebSocket | null = null;
  private seq = 0;
  private retry = 0;
  private closed = false;
  private view: ViewSpec | null = null;
  private output: OutputSpec | null = null;
  /// The backdrop last sent (`set_lighting` replaces it on the server; `restore` sends it again).
  private backdrop: BackdropSpec | null = null;
  private mode: string | null = null;
  private material: unknown = null;
  /// The lighting as the server holds it (index → RGB), what update_lighting deltas are against;
  /// empty while the lighting is SH coefficients.
  readonly lighting = new Map<number, [number, number, number]>();
  /// The SH coefficients last sent (the SH mode's lighting), until Haar coefficients replace them.
  private sh: ShLighting | null = null;
  private resolution = 0;
  /// Send time of each control message by sequence number (for the network share of latency).
  readonly sentAt = new Map<number, number>();
  /// The kind of each control message by sequence number (to place the server's errors).
  private readonly kinds = new Map<number, string>();
  /// The control sequence number the last frame shown reflected.
  lastReflected = 0;
  /// Bytes of control messages sent (JSON text).
  bytesSent = 0;
  /// The frames being shown, in arrival order.
  private shown: Promise<void> = Promise.resolve();

  constructor(
    private readonly url: string,
    private readonly events: SessionEvents,
  ) {
    this.connect();
  }

  /// Sequence number of the last control message sent.
  get lastSent(): number {
    return this.seq;
  }

  get isOpen(): boolean {
    return this.socket?.readyState === WebSocket.OPEN;
  }

  close(): void {
    this.closed = true;
    this.socket?.close(1000, "client closed the session");
  }

  /// Drops the connection as a network failure would (for tests of the reconnection).
  dropForTest(): void {
    this.socket?.close(4000, "dropped by the client's test hook");
  }

  setView(view: ViewSpec): void {
    this.view = view;
    this.send({ type: "set_view", seq: this.next(), view });
  }

  setOutput(output: OutputSpec): void {
    this.output = output;
    this.send({ type: "set_output", seq: this.next(), output });
  }

  /// Shows `backdrop`'s full map behind the scene (null: what the coefficients reconstruct); sent
  /// only when it changed.
  setBackdrop(backdrop: BackdropSpec | null): void {
    if (JSON.stringify(backdrop) === JSON.stringify(this.backdrop)) {
      return;
    }
    this.backdrop = backdrop;
    this.send({ type: "set_backdrop", seq: this.next(), backdrop });
  }

  setMode(mode: string): void {
    this.mode = mode;
    this.send({ type: "set_mode", seq: this.next(), mode });
  }

  setMaterial(material: unknown): void {
    this.material = material;
    this.send({ type: "set_material", seq: this.next(), material });
  }

  /// Sends lighting changes (already applied to `lighting` by the caller) for basis `resolution`,
  /// with `backdrop`, the environment they were computed from, in the same message when it moved:
  /// no frame shows the new lighting over the old backdrop. After SH lighting the server holds no
  /// Haar lighting a delta could apply to, so the whole lighting goes as `set_lighting`.
  updateLighting(resolution: number, changes: LightingTerm[], backdrop: BackdropSpec | null): void {
    this.resolution = resolution;
    if (this.sh) {
      this.sh = null;
      this.backdrop = backdrop;
      this.sendHaar();
      return;
    }
    const moved = JSON.stringify(backdrop) !== JSON.stringify(this.backdrop);
    if (changes.length > 0) {
      const carried = moved && backdrop ? backdrop : undefined;
      this.send({ type: "update_lighting", seq: this.next(), resolution, changes, backdrop: carried });
      if (carried) {
        this.backdrop = carried;
      }
    }
    // What the update did not carry: a backdrop dropped (null), or moved without a change.
    this.setBackdrop(backdrop);
  }

  /// Sends SH coefficients (the SH mode's lighting, as the browser projected it) with the
  /// environment they came from as their backdrop. The server's Haar lighting becomes their
  /// reconstruction, so `lighting` is emptied: the next Haar update sends every term.
  setShLighting(lighting: ShLighting, backdrop: BackdropSpec | null): void {
    this.sh = lighting;
    this.backdrop = backdrop;
    this.lighting.clear();
    this.sendSh();
  }

  private sendSh(): void {
    const c = this.sh!.coefficients;
    const coefficients = Array.from({ length: c.length / 3 }, (_, i) => [c[3 * i]!, c[3 * i + 1]!, c[3 * i + 2]!] as [number, number, number]);
    this.send({
      type: "set_lighting",
      seq: this.next(),
      lighting: { kind: "sh", lighting: { order: this.sh!.order, coefficients }, backdrop: this.backdrop ?? undefined },
    });
  }

  /// The whole Haar lighting with the backdrop (`set_lighting` replaces both).
  private sendHaar(): void {
    const terms = [...this.lighting].map(([index, rgb]) => ({ index, rgb }));
    this.send({
      type: "set_lighting",
      seq: this.next(),
      lighting: { kind: "coefficients", lighting: { resolution: this.resolution, terms }, backdrop: this.backdrop ?? undefined },
    });
  }

  private next(): number {
    this.seq += 1;
    return this.seq;
  }

  private send(message: ControlMessage): void {
    if ("seq" in message) {
      this.sentAt.set(message.seq, performance.now());
      this.kinds.set(message.seq, message.type);
      if (this.sentAt.size > 256) {
        const oldest = this.sentAt.keys().next().value!;
        this.sentAt.delete(oldest);
        this.kinds.delete(oldest);
      }
    }
    if (this.isOpen) {
      const text = encodeControl(message);
      this.bytesSent += text.length;
      this.socket!.send(text);
    }
  }

  private connect(): void {
    this.events.status("connecting", this.retry === 0 ? "connecting" : `reconnecting (attempt ${this.retry})`);
    const socket = new WebSocket(this.url);
    socket.binaryType = "arraybuffer";
    this.socket = socket;
    socket.onopen = () => {
      socket.send(JSON.stringify({ type: "hello", protocol_version: PROTOCOL_VERSION } satisfies ControlMessage));
    };
    socket.onmessage = async (event) => {
      if (typeof event.data === "string") {
        const message = JSON.parse(event.data) as ServerMessage;
        if (message.type === "welcome") {
          this.retry = 0;
          this.events.status("open", `connected (${message.scene.backend})`);
          this.restore();
          this.events.welcome(message.scene);
        } else {
          this.events.error(message.code, message.message, message.seq, message.seq !== null ? (this.kinds.get(message.seq) ?? null) : null);
        }
        return;
      }
      const receivedAt = performance.now();
      const data = event.data as ArrayBuffer;
      // Frames are shown in the order they arrived (decoding is asynchronous: a later, smaller
      // frame could otherwise be drawn before an earlier one and be overdrawn by it).
      this.shown = this.shown.then(async () => {
        try {
          const { header, image } = decodeFrame(data);
          const type = header.format === "jpeg" ? "image/jpeg" : header.format === "png" ? "image/png" : "image/x-exr";
          await this.events.frame(header, new Blob([image as BlobPart], { type }), receivedAt);
          this.lastReflected = header.controlSeq;
          if (socket.readyState === WebSocket.OPEN) {
            socket.send(JSON.stringify({ type: "ack", frame: header.frame } satisfies ControlMessage));
          }
        } catch (e) {
          this.events.error("bad_frame", String(e), null, null);
        }
      });
    };
    socket.onclose = (event) => {
      if (this.socket !== socket) {
        return;
      }
      if (this.closed) {
        this.events.status("closed", "closed");
        return;
      }
      // Backoff: 0.25 s, 0.5 s, 1 s, … up to 8 s.
      const delay = Math.min(8000, 250 * 2 ** this.retry);
      this.retry += 1;
      this.events.status("closed", `connection lost (${event.code}${event.reason ? `: ${event.reason}` : ""}); retrying in ${(delay / 1000).toFixed(1)} s`);
      setTimeout(() => this.connect(), delay);
    };
  }

  /// After a (re)connection: the whole state, the lighting as full coefficients.
  private restore(): void {
    if (this.mode) {
      this.send({ type: "set_mode", seq: this.next(), mode: this.mode });
    }
    if (this.material) {
      this.send({ type: "set_material", seq: this.next(), material: this.material });
    }
    if (this.output) {
      this.send({ type: "set_output", seq: this.next(), output: this.output });
    }
    if (this.view) {
      this.send({ type: "set_view", seq: this.next(), view: this.view });
    }
    // The lighting carries the backdrop (a `set_lighting` replaces both).
    if (this.sh) {
      this.sendSh();
    } else if (this.resolution > 0) {
      this.sendHaar();
    } else if (this.backdrop) {
      this.send({ type: "set_backdrop", seq: this.next(), backdrop: this.backdrop });
    }
  }
}
