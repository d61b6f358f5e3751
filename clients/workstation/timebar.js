// The iEEG time bar: the feature overview of a recording with its event markers, the time cursor (click or drag),
// play/pause and speed, and a trace strip of the selected channels from the decimated signal endpoint. The 3D
// contact colours follow the time cursor on the server; this only draws the recording.

import { FEATURES, featureValue, loadOverview } from "../shared/features.js";

const $ = (id) => document.getElementById(id);
const TRACE_WINDOW_S = 10;
const MAX_TRACES = 8;

export class TimeBar {
  constructor(actions) {
    this.actions = actions;
    this.selected = [];
    this.overview = null;
    this.frameT = null;
    this.traces = null;
    $("play").onclick = () => this.togglePlay();
    $("speed").onchange = () => this.sendTime({ speed: Number($("speed").value) });
    $("feature").onchange = () => { this.sendTime({ feature: $("feature").value }); this.loadOverview(); };
    $("recording").onchange = () => this.useRecording($("recording").value);
    const overview = $("overview");
    const scrub = (e) => {
      if (!this.rec) return;
      const rect = overview.getBoundingClientRect();
      const t = Math.max(0, Math.min(1, (e.clientX - rect.left) / rect.width)) * this.rec.duration_s;
      this.sendTime({ t_s: Math.round(t * 1000) / 1000 });
    };
    overview.addEventListener("pointerdown", (e) => { overview.setPointerCapture(e.pointerId); this.scrubbing = true; scrub(e); });
    overview.addEventListener("pointermove", (e) => this.scrubbing && scrub(e));
    overview.addEventListener("pointerup", () => { this.scrubbing = false; });
    new ResizeObserver(() => this.draw()).observe(overview);
  }

  show(ui) {
    this.ui = ui;
    this.selected = [];
    const recs = ui.caseRecord.ieeg ?? [];
    $("timebar").hidden = !recs.length;
    const pick = $("recording");
    pick.innerHTML = "";
    for (const r of recs) pick.add(new Option(r.label || r.id, r.id));
    pick.hidden = recs.length < 2;
    if (recs.length) this.useRecording(recs[0].id);
  }

  useRecording(id) {
    this.rec = (this.ui.caseRecord.ieeg ?? []).find((r) => r.id === id) ?? null;
    const names = this.rec?.features?.names ?? [];
    for (const option of $("feature").options) option.disabled = !names.includes(option.value);
    this.loadOverview();
    this.loadTraces();
  }

  featureName() {
    return FEATURES[this.feature()] ?? this.feature();
  }

  feature() {
    return this.ui?.local?.feature ?? $("feature").value;
  }

  /** The time the view shows: the server's while playing, else the cursor the session holds. */
  now() {
    const L = this.ui?.local;
    if (!L) return null;
    if (L.playing && this.frameT !== null) return this.frameT;
    return L.time_s;
  }

  sendTime(fields) {
    const L = this.ui?.local;
    if (!L) return;
    const t = fields.t_s !== undefined ? fields.t_s : (this.now() ?? 0);
    Object.assign(L, fields, { time_s: t });
    this.actions.control({ op: "time", t_s: t, ...fields }, "time");
    this.draw();
    this.maybeLoadTraces();
  }

  togglePlay() {
    if (!this.rec || !this.ui?.local) return;
    const playing = !this.ui.local.playing;
    this.sendTime({ playing, speed: Number($("speed").value) });
  }

  nudge(seconds) {
    if (!this.rec) return;
    this.sendTime({ t_s: Math.max(0, Math.min(this.rec.duration_s, (this.now() ?? 0) + seconds)) });
  }

  /** The time of the frame on screen (frame messages carry it). */
  frameTime(t) {
    if (t === this.frameT) return;
    this.frameT = t;
    this.draw();
    if (this.ui?.local?.playing) this.maybeLoadTraces();
  }

  sync(ui) {
    const L = ui.local;
    if (ui.joined) this.followSelection(L.selected ?? []);
    $("play").textContent = L.playing ? "❚❚" : "▶";
    $("speed").value = String(L.speed);
    if ($("feature").value !== L.feature) {
      $("feature").value = L.feature;
      this.loadOverview();
    }
    this.draw();
  }

  async loadOverview() {
    const asked = (this.overviewAsked = (this.overviewAsked ?? 0) + 1);
    const width = Math.max(100, Math.round($("overview").clientWidth || 800));
    const overview = await loadOverview(this.ui.api, this.ui.caseRecord.id, this.rec, this.feature(), width);
    if (asked !== this.overviewAsked) return; // a newer request (another feature or recording) answers instead
    this.overview = overview;
    this.draw();
  }

  /** A contact's feature value at the time cursor (mean over its channels), or null. */
  valueOf(contact) {
    return featureValue(this.overview, contact, this.now());
  }

  selectContact(contact, add) {
    const names = contact.channels?.length ? contact.channels : [contact.name];
    this.selected = add ? [...new Set([...this.selected, ...names])].slice(-MAX_TRACES) : names.slice(0, MAX_TRACES);
    const picked = this.ui.panel.contacts.filter((c) => (c.channels ?? [c.name]).some((n) => this.selected.includes(n))).map((c) => c.name);
    this.ui.panel.markSelected(new Set(picked));
    this.loadTraces();
    this.actions.control({ op: "select", contacts: picked.slice(0, 32) }, "select"); // followers see them too
  }

  /** A follower: the presenter's picked contacts, their traces shown here too. */
  followSelection(names) {
    const key = names.join(",");
    if (key === this.followed) return;
    this.followed = key;
    const picked = this.ui.panel.contacts.filter((c) => names.includes(c.name));
    this.selected = picked.flatMap((c) => c.channels?.length ? c.channels : [c.name]).slice(0, MAX_TRACES);
    this.ui.panel.markSelected(new Set(names));
    this.loadTraces();
  }

  maybeLoadTraces() {
    const t = this.now() ?? 0;
    const w = this.traces;
    if (!w || t < w.t0 + TRACE_WINDOW_S * 0.2 || t > w.t1 - TRACE_WINDOW_S * 0.2) this.loadTraces();
    else this.drawTraces();
  }

  async loadTraces() {
    const rec = this.rec;
    if (!rec || !this.selected.length) {
      this.traces = null;
      return this.drawTraces();
    }
    const t = this.now() ?? 0;
    const t0 = Math.max(0, Math.min(t - TRACE_WINDOW_S / 2, rec.duration_s - TRACE_WINDOW_S));
    const t1 = Math.min(rec.duration_s, t0 + TRACE_WINDOW_S);
    if (this.loading) {
      this.reloadTraces = true; // asked again while loading: load once more when this one is back
      return;
    }
    this.loading = true;
    try {
      const width = Math.max(200, Math.round($("traces").clientWidth || 800));
      const q = new URLSearchParams({ channels: this.selected.join(","), t0: t0.toFixed(3), t1: t1.toFixed(3), max_points: width });
      this.traces = { ...(await this.ui.api.get(`/api/v1/cases/${this.ui.caseRecord.id}/ieeg/${rec.id}/signal?${q}`)), t0, t1 };
    } catch (exc) {
      this.traces = { error: exc.message, t0, t1 };
    } finally {
      this.loading = false;
    }
    if (this.reloadTraces) {
      this.reloadTraces = false;
      return this.loadTraces();
    }
    this.drawTraces();
  }

  draw() {
    const canvas = $("overview");
    const ctx = fit(canvas);
    if (!ctx) return;
    const { width: w, height: h } = canvas;
    ctx.fillStyle = "#15191e";
    ctx.fillRect(0, 0, w, h);
    const rec = this.rec;
    if (!rec) return;
    const o = this.overview;
    if (o?.values?.length) {
      const n = o.values[0].length;
      const agg = Array.from({ length: n }, (_, j) => Math.max(...o.values.map((row) => row[j])));
      const sorted = agg.filter(Number.isFinite).sort((a, b) => a - b);
      const top = sorted[Math.floor(sorted.length * 0.99)] || 1;
      ctx.fillStyle = "#3d6f99";
      for (let j = 0; j < n; j++) {
        const x = ((o.start_s + j * o.step_s) / rec.duration_s) * w;
        const v = Math.max(0, Math.min(1, agg[j] / top));
        ctx.fillRect(x, h - v * (h - 4), Math.max(1, w / n), v * (h - 4));
      }
    }
    const dpr = window.devicePixelRatio || 1;
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    for (const ev of rec.events ?? []) {
      const x = (ev.onset_s / rec.duration_s) * w;
      ctx.fillStyle = "#ff6b6b";
      ctx.fillRect(x, 0, Math.max(1, dpr), h);
      ctx.fillText(ev.label ?? "event", x + 3 * dpr, 12 * dpr);
    }
    const t = this.now();
    if (t !== null && t !== undefined) {
      ctx.fillStyle = "#ffd54f";
      ctx.fillRect((t / rec.duration_s) * w - dpr, 0, 2 * dpr, h);
    }
    $("time-readout").textContent = `${t === null || t === undefined ? "–" : clock(t)} / ${clock(rec.duration_s)}`;
    this.drawTraces();
  }

  drawTraces() {
    const canvas = $("traces");
    const ctx = fit(canvas);
    if (!ctx) return;
    const { width: w, height: h } = canvas;
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = "#101317";
    ctx.fillRect(0, 0, w, h);
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    const tr = this.traces;
    ctx.fillStyle = "#8d98a5";
    if (!tr) return ctx.fillText("no channels selected", 8 * dpr, 16 * dpr);
    if (tr.error) return ctx.fillText(`traces could not be read: ${tr.error}`, 8 * dpr, 16 * dpr);
    const lanes = tr.channels.length;
    const laneH = h / lanes;
    const xOf = (t) => ((t - tr.t0) / (tr.t1 - tr.t0)) * w;
    tr.channels.forEach((name, i) => {
      const series = tr.mode === "raw" ? [tr.values[i]] : [tr.min[i], tr.max[i]];
      const all = series.flat().filter(Number.isFinite).map(Math.abs).sort((a, b) => a - b);
      const amp = all[Math.floor(all.length * 0.98)] || 1;
      const mid = laneH * (i + 0.5);
      ctx.strokeStyle = "#7fd1ff";
      ctx.lineWidth = dpr;
      if (tr.mode === "raw") {
        ctx.beginPath();
        tr.values[i].forEach((v, k) => {
          const x = xOf(tr.start_s + k * tr.step_s);
          const y = mid - (v / amp) * laneH * 0.45;
          if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y);
        });
        ctx.stroke();
      } else {
        ctx.fillStyle = "#7fd1ff";
        tr.min[i].forEach((lo, k) => {
          const x = xOf(tr.start_s + k * tr.step_s);
          const y1 = mid - (tr.max[i][k] / amp) * laneH * 0.45;
          const y0 = mid - (lo / amp) * laneH * 0.45;
          ctx.fillRect(x, y1, Math.max(1, dpr), Math.max(1, y0 - y1));
        });
      }
      ctx.fillStyle = "#e6e9ec";
      ctx.fillText(name, 4 * dpr, mid - laneH * 0.3 + 10 * dpr);
    });
    const t = this.now();
    if (t !== null && t !== undefined && t >= tr.t0 && t <= tr.t1) {
      ctx.fillStyle = "#ffd54f";
      ctx.fillRect(xOf(t) - dpr / 2, 0, dpr, h);
    }
  }
}

function fit(canvas) {
  if (!canvas.clientWidth) return null;
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(canvas.clientWidth * dpr);
  const h = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== w || canvas.height !== h) Object.assign(canvas, { width: w, height: h });
  return canvas.getContext("2d");
}

export function clock(seconds) {
  const m = Math.floor(seconds / 60);
  const s = seconds - m * 60;
  return `${m}:${s.toFixed(1).padStart(4, "0")}`;
}
