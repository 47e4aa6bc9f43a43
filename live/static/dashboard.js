// dualtrain live dashboard: frames from /ws (decimated on the server), drawn with uPlot; controls to /control.
(function () {
  "use strict";
  const KEEP = 3000, KEEP_WINDOWS = 2000;
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  $("token").value = params.get("token") || "";
  const S = { t: [], omega: [], budget: [], xe: [], xt: [], xr: [], target: [] };
  const W = { n: [], phi: [], ratio: [] };
  const counts = { guard: 0, watchdog: 0, filter: 0, timeout: 0, fallback: 0 };
  let session = null, lastTarget = null, ended = null;
  window.dashLatency = [];   // ms from a sample's arrival at the server to its frame drawn (read by tests)
  window.dashFrames = 0;

  const width = () => Math.max(400, document.querySelector(".charts").clientWidth - 10);
  const mk = (id, series, scales) => new uPlot({ width: width(), height: 170, series: series,
    scales: scales || { x: { time: false } }, axes: [{}, {}] }, [[]].concat(series.slice(1).map(() => [])), $(id));
  const cOmega = mk("chart-omega", [{ label: "t (s)" }, { label: "ω applied", stroke: "#2266cc" },
    { label: "target", stroke: "#e67e22", paths: uPlot.paths.stepped({ align: 1 }) }]);
  const cWin = mk("chart-window", [{ label: "window" }, { label: "Φ_Δ", stroke: "#16a085" },
    { label: "Δ/ε", stroke: "#c0392b" }]);
  const cBudget = mk("chart-budget", [{ label: "t (s)" }, { label: "budget spent", stroke: "#8e44ad" }]);
  const cTr = mk("chart-traces", [{ label: "t (s)" }, { label: "X_E", stroke: "#555" },
    { label: "X_T", stroke: "#27ae60" }, { label: "X_R", stroke: "#2266cc" }]);

  function trim(obj, n) { for (const k in obj) if (obj[k].length > n) obj[k].splice(0, obj[k].length - n); }
  const fmt = (v, d) => (v === null || v === undefined || Number.isNaN(v)) ? "–" : Number(v).toFixed(d);

  function onFrame(f) {
    for (const s of f.samples) {
      S.t.push(s.t); S.omega.push(s.omega); S.budget.push(s.budget);
      S.xe.push(s.xe[0]); S.xt.push(s.xt[0]); S.xr.push(s.xr[0]); S.target.push(lastTarget);
    }
    for (const w of f.windows) {
      W.n.push(w.window); W.phi.push(w.phi); W.ratio.push(w.delta_over_eps); lastTarget = w.target;
      $("target").textContent = fmt(w.target, 3); $("phi").textContent = fmt(w.phi, 3);
      $("delta").textContent = fmt(w.delta_over_eps, 3);
    }
    for (const m of f.markers) {
      counts[m.kind] = (counts[m.kind] || 0) + 1;
      const li = document.createElement("li");
      li.textContent = m.kind + (m.t !== null ? " at " + fmt(m.t, 3) + " s" : " in window " + m.window);
      $("markers").prepend(li);
      while ($("markers").children.length > 50) $("markers").lastChild.remove();
    }
    trim(S, KEEP); trim(W, KEEP_WINDOWS);
    if (f.samples.length) {
      const last = f.samples[f.samples.length - 1];
      $("omega").textContent = fmt(last.omega, 3); $("budget").textContent = fmt(100 * last.budget, 1) + " %";
      cOmega.setData([S.t, S.omega, S.target]); cBudget.setData([S.t, S.budget]);
      cTr.setData([S.t, S.xe, S.xt, S.xr]);
      requestAnimationFrame(() => {
        window.dashLatency.push(Date.now() - 1000 * last.arrived);
        if (window.dashLatency.length > 500) window.dashLatency.shift();
      });
    }
    if (f.windows.length) cWin.setData([W.n, W.phi, W.ratio]);
    $("mode").textContent = f.mode || "–";
    const h = f.health || {};
    if (h.session && !session) {
      session = h.session;
      $("session").textContent = `${session.rate_hz} Hz, ${session.window_samples} samples a window, ` +
        `ε = ${fmt(100 * session.rmse_limit, 3)} cm, ζ = ${session.max_authority}`;
    }
    if (f.ended && !ended) {  // the station's BYE: everything above stays as the session left it
      ended = f.ended;
      $("session").textContent += ` · session ended: ${ended.windows} windows, mean ω ${fmt(ended.mean_omega, 3)}, ` +
        `${ended.violations} over ε`;
    }
    $("counts").textContent = Object.entries(counts).map(([k, v]) => `${k}: ${v}`).join(" · ");
    const dl = $("health"); dl.textContent = "";
    const rows = [["telemetry datagrams", h.telemetry], ["decisions sent / re-sent", `${h.decisions_sent} / ${h.resends}`],
      ["acks applied / expired", h.acks ? `${h.acks.applied} / ${h.acks.expired}` : "–"],
      ["dropped (all reasons)", h.dropped ? Object.values(h.dropped).reduce((a, b) => a + b, 0) : "–"],
      ["telemetry gap p99", fmt(h.telemetry_gap_p99_ms, 1) + " ms"],
      ["decision latency p99", fmt(h.decision_latency_p99_ms, 1) + " ms"],
      ["ε in force", f.rmse_limit ? fmt(100 * f.rmse_limit, 3) + " cm (tightened)" : "the station's"]];
    for (const [k, v] of rows) {
      const dt = document.createElement("dt"); dt.textContent = k; dl.appendChild(dt);
      const dd = document.createElement("dd"); dd.textContent = v === undefined ? "–" : v; dl.appendChild(dd);
    }
    window.dashFrames += 1;
  }

  function connect() {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws?token=${encodeURIComponent($("token").value)}`);
    ws.onmessage = (ev) => onFrame(JSON.parse(ev.data));
    ws.onclose = () => { if (!ended) $("session").textContent += " (disconnected)"; };
  }

  async function send(action, value, confirm) {
    const r = await fetch("/control", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ token: $("token").value, action: action, value: value, confirm: !!confirm }) });
    const res = await r.json();
    $("status").textContent = res.accepted ? `${action}: done (mode ${res.mode})` : `${action} refused: ${res.reason}`;
    $("status").className = res.accepted ? "" : "refused";
    if (!res.accepted && /confirmation/.test(res.reason) && window.confirm(res.reason + ": loosen ε?")) {
      return send(action, value, true);
    }
    return res;
  }
  $("takeover").onclick = () => send("takeover");
  $("pause").onclick = () => send("pause");
  $("resume").onclick = () => send("resume");
  $("end").onclick = () => send("end");
  $("tighten").onclick = () => send("tighten", Number($("eps").value) / 100);
  window.addEventListener("resize", () => { for (const c of [cOmega, cWin, cBudget, cTr]) c.setSize({ width: width(), height: 170 }); });
  connect();
})();
