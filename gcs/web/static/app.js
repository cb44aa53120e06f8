// The farm's live map (docs/livemap.md): the plan from api/plan.geojson, the fleet live from the
// WebSocket api/live, commands to POST api/commands with the operator's token. Served by the
// central server (docs/farmbus.md), api/config lists the farms and each farm's API is under
// farm/<id>/: the page shows the farm of ?farm=<id> (the first by default), every farm's
// summary, the separation warnings and the other farms' AUPs in them.
"use strict";

(function () {
  const PALETTE = ["#1f618d", "#b03a2e", "#1e8449", "#7d3c98", "#b9770e", "#117a65", "#2e4053", "#a04000"];
  const POND_STYLE = {
    waiting: { color: "#2471a3", weight: 1.5, fillColor: "#aed6f1", fillOpacity: 0.45 },
    active: { color: "#b9770e", weight: 2.5, fillColor: "#f9e79f", fillOpacity: 0.6 },
    done: { color: "#1e8449", weight: 1.5, fillColor: "#abebc6", fillOpacity: 0.55 },
    // A distress call (low dissolved oxygen): waiting or an AUP on its way; then answered.
    distress: { color: "#c0392b", weight: 4, fillColor: "#f1948a", fillOpacity: 0.75 },
    answered: { color: "#c0392b", weight: 2.5, fillColor: "#abebc6", fillOpacity: 0.55, dashArray: "5 4" },
  };
  const TRAIL_POINTS = 600;
  const EVENTS_SHOWN = 60;

  const state = {
    ready: false, config: null, status: null, ponds: [], markers: {}, trails: {}, eventMarkers: [],
    lastEventId: 0, messages: 0, base: "", farm: null, neighbours: {},
  };
  window.haucs = state; // for the browser tests and the curious operator

  const el = (id) => document.getElementById(id);
  const fmt = (v, digits, unit) => (v === null || v === undefined ? "–" : v.toFixed(digits) + (unit || ""));

  function duration(s) {
    if (s === null || s === undefined) return "–";
    const m = Math.round(s / 60);
    return m < 60 ? m + " min" : Math.floor(m / 60) + " h " + (m % 60) + " min";
  }

  function colorOf(sysid) { return PALETTE[(sysid - 1) % PALETTE.length]; }

  async function getJson(path) {
    const r = await fetch(path, { headers: { Accept: "application/json" } });
    if (!r.ok) throw new Error(path + ": HTTP " + r.status);
    return r.json();
  }

  let map = null;

  function makeMap(config) {
    map = L.map("map", { zoomControl: true, preferCanvas: false });
    if (config.tiles_url) {
      L.tileLayer(config.tiles_url, { attribution: config.tiles_attribution || "", maxZoom: 21 }).addTo(map);
    } else {
      el("map").classList.add("plain");
    }
    L.control.scale({ position: "topleft", metric: true, imperial: false, maxWidth: 160 }).addTo(map);
    map.setView([0, 0], 2);
  }

  function drawPlan(geo) {
    const pondLayer = L.geoJSON(geo, {
      filter: (f) => f.properties.kind === "pond",
      style: () => POND_STYLE.waiting,
      onEachFeature: (f, layer) => {
        layer.bindTooltip(f.properties.name, { sticky: true });
        state.ponds.push({ name: f.properties.name, layer: layer });
      },
    }).addTo(map);
    L.geoJSON(geo, {
      filter: (f) => f.properties.kind === "path",
      style: (f) => ({ color: colorOf(aupIndex(f.properties.aup)), weight: 1.5, opacity: 0.7, dashArray: "4 4" }),
    }).addTo(map);
    L.geoJSON(geo, {
      filter: (f) => f.properties.kind === "sample",
      pointToLayer: (f, ll) => L.circleMarker(ll, { radius: 3, color: "#17202a", weight: 1, fillOpacity: 0.8 }),
    }).addTo(map);
    const bounds = pondLayer.getBounds();
    if (bounds.isValid()) map.fitBounds(bounds, panelPadding());
  }

  // The map's free part: beside the panel on a wide screen, above it on a phone.
  function panelPadding() {
    const p = el("panel").getBoundingClientRect();
    const atBottom = p.bottom >= window.innerHeight - 1 && p.left <= 1;
    return atBottom
      ? { paddingTopLeft: [16, 16], paddingBottomRight: [16, p.height + 16] }
      : { paddingTopLeft: [16, 16], paddingBottomRight: [p.width + 24, 16] };
  }

  function aupIndex(name) {
    const m = /(\d+)$/.exec(name || "");
    return m ? parseInt(m[1], 10) : 1;
  }

  function updatePonds(ponds) {
    for (const p of ponds || []) {
      const pond = state.ponds[p.index];
      if (!pond) continue;
      pond.state = p.state;
      pond.call = p.call ? p.call.state : null;
      const style = pond.call === "answered" ? "answered" : (pond.call ? "distress" : p.state);
      pond.layer.setStyle(POND_STYLE[style] || POND_STYLE.waiting);
      const when = p.last_done_at ? "last done " + p.last_done_at.slice(11, 19) : "not done yet";
      pond.layer.setTooltipContent(p.name + ": " + p.state + ", " + when + callText(p.call));
    }
  }

  function callText(c) {
    if (!c) return "";
    const low = "; DISTRESS: DO " + c.do_mg_l.toFixed(1) + " mg/L, ";
    if (c.state === "sent") return low + "AUP " + c.sysid + " on its way (" + Math.round(c.for_s) + " s)";
    if (c.state === "waiting") return low + "waiting (" + (c.reason || "no AUP yet") + ")";
    return low + "answered by AUP " + c.sysid + " in " + Math.round(c.response_s) + " s";
  }

  function aupIcon(a) {
    const cls = "aup-icon" + (a.link === "lost" ? " lost" : "") + (a.held ? " held" : "");
    return L.divIcon({
      className: cls,
      html: '<div class="arrow"></div><div class="label">' + a.sysid + "</div>",
      iconSize: [28, 28],
      iconAnchor: [14, 14],
    });
  }

  function aupPopup(a) {
    const wind = a.wind_n_m_s === null ? "–" :
      Math.hypot(a.wind_n_m_s, a.wind_e_m_s).toFixed(1) + " m/s";
    return "<b>" + escapeHtml(a.name) + "</b> (sysid " + a.sysid + ")<br>" +
      escapeHtml(a.state) + (a.phase ? " / " + escapeHtml(a.phase) : "") + (a.held ? ", held" : "") + "<br>" +
      "battery " + (a.battery_pct === null ? "–" : a.battery_pct + " %") + ", link " + escapeHtml(a.link) + "<br>" +
      "alt " + fmt(a.alt_m, 1, " m") + ", wind " + wind + "<br>" +
      "ETA " + duration(a.eta_s);
  }

  function escapeHtml(s) {
    return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
  }

  function updateAups(aups) {
    for (const a of aups) {
      if (a.lat_deg === null || a.lon_deg === null) continue;
      const ll = [a.lat_deg, a.lon_deg];
      let m = state.markers[a.sysid];
      if (!m) {
        m = L.marker(ll, { icon: aupIcon(a), title: a.name, keyboard: false }).addTo(map);
        m.bindPopup("");
        state.markers[a.sysid] = m;
        state.trails[a.sysid] = L.polyline([], { color: colorOf(a.sysid), weight: 2, opacity: 0.9 }).addTo(map);
      } else {
        m.setLatLng(ll);
        m.setIcon(aupIcon(a));
      }
      m.setPopupContent(aupPopup(a));
      m.haucs = a;
      const arrow = m.getElement() && m.getElement().querySelector(".arrow");
      if (arrow && a.heading_deg !== null) arrow.style.transform = "rotate(" + a.heading_deg + "deg)";
      const trail = state.trails[a.sysid];
      const pts = trail.getLatLngs();
      const last = pts[pts.length - 1];
      if (!last || last.lat !== ll[0] || last.lng !== ll[1]) {
        trail.addLatLng(ll);
        if (pts.length > TRAIL_POINTS) trail.setLatLngs(pts.slice(-TRAIL_POINTS));
      }
    }
  }

  function updatePanel(st) {
    const farm = st.farm_wind_n_m_s === null ? "not converged" :
      Math.hypot(st.farm_wind_n_m_s, st.farm_wind_e_m_s).toFixed(1) + " m/s from " +
      ((Math.atan2(-st.farm_wind_e_m_s, -st.farm_wind_n_m_s) * 180 / Math.PI + 360) % 360).toFixed(0) + "°";
    const w = st.weather;
    const station = !w ? "" : "; weather station " + Math.hypot(w.wind_n_m_s, w.wind_e_m_s).toFixed(1) +
      " m/s" + (w.gust_m_s === null ? "" : ", gusts " + w.gust_m_s.toFixed(1)) +
      (w.fresh ? "" : " (stale: " + Math.round(w.age_s) + " s old, ignored)");
    el("wind").textContent = "farm wind: " + farm + station + (st.protect ? " — PROTECTIVE LANDING" : "");
    el("summary").textContent = "round " + st.round + ": " + st.resolved + "/" + st.total +
      " way-points" + (st.time_of_day ? " at " + st.time_of_day : "");
    const calls = el("calls");
    calls.replaceChildren();
    for (const p of st.ponds || []) {
      if (!p.call) continue;
      const li = document.createElement("li");
      li.textContent = p.name + callText(p.call).slice(1);
      if (p.call.state === "answered") li.className = "answered";
      calls.appendChild(li);
    }
    const body = el("fleet").tBodies[0];
    body.replaceChildren();
    const select = el("target");
    for (const a of st.aups) {
      const tr = body.insertRow();
      tr.dataset.sysid = a.sysid;
      if (a.link === "lost") tr.classList.add("lost");
      if (a.held) tr.classList.add("held");
      const done = a.waypoints_total ? a.waypoints_done + "/" + a.waypoints_total : "–";
      const phase = (a.phase || a.state) + (a.held ? " (held)" : "");
      const cells = [a.name, phase, a.battery_pct === null ? "–" : a.battery_pct + "%", a.link, done, duration(a.eta_s)];
      for (const c of cells) tr.insertCell().textContent = c;
      if (!select.querySelector('option[value="' + a.sysid + '"]')) {
        const o = document.createElement("option");
        o.value = String(a.sysid);
        o.textContent = a.name + " (" + a.sysid + ")";
        select.appendChild(o);
      }
    }
  }

  function eventText(e) {
    const t = (e.wall || "").slice(11, 19);
    const skip = new Set(["event", "t_s", "wall", "id", "notices", "segments", "result"]);
    const parts = [];
    for (const [k, v] of Object.entries(e)) {
      if (skip.has(k) || v === null || typeof v === "object") continue;
      parts.push(k + "=" + v);
    }
    if (e.result) parts.push(Object.entries(e.result).map(([k, v]) => k + ": " + v).join("; "));
    return t + " " + e.event + " " + parts.join(" ");
  }

  function addEvents(events) {
    const list = el("events");
    for (const e of events) {
      if (e.id <= state.lastEventId) continue;
      state.lastEventId = e.id;
      if (e.event === "wind") continue; // the farm wind is shown above the list
      const li = document.createElement("li");
      li.textContent = eventText(e);
      if (["lost", "protect", "battery_low", "unassigned", "distress", "distress_waiting"].includes(e.event)) li.className = "bad";
      if (["reassign", "awaiting_rejoin", "command", "held", "rejoined", "probe", "distress_sent"].includes(e.event)) li.className = "warn";
      list.prepend(li);
      while (list.children.length > EVENTS_SHOWN) list.lastChild.remove();
      markEvent(e);
    }
  }

  function markEvent(e) {
    let lat = e.lat_deg, lon = e.lon_deg;
    if ((lat === undefined || lat === null) && e.event === "lost" && state.markers[e.sysid]) {
      const ll = state.markers[e.sysid].getLatLng();
      lat = ll.lat; lon = ll.lng;
    }
    if (lat === undefined || lat === null) return;
    let symbol = null;
    if (e.event === "sortie_end" && e.outcome === "diverted") symbol = "⚓";
    if (e.event === "lost") symbol = "✖";
    if (!symbol) return;
    const m = L.marker([lat, lon], {
      icon: L.divIcon({ className: "event-icon", html: symbol, iconSize: [20, 20] }),
      title: eventText(e),
    }).addTo(map);
    m.bindTooltip(eventText(e));
    state.eventMarkers.push(m);
  }

  function onStatus(st) {
    state.status = st;
    state.messages += 1;
    updatePonds(st.ponds);
    updateAups(st.aups);
    updatePanel(st);
    if (st.server) updateServer(st.server);
  }

  // ---- the central server: several farms --------------------------------------------------

  function chooseFarm(farms) {
    const asked = new URLSearchParams(location.search).get("farm");
    state.farm = farms.includes(asked) ? asked : farms[0];
    state.base = "farm/" + encodeURIComponent(state.farm) + "/";
    el("farm").hidden = false;
    el("server").hidden = false;
    el("farm").addEventListener("change", () => {
      location.search = "?farm=" + encodeURIComponent(el("farm").value);
    });
    addFarmOptions(farms);
  }

  function addFarmOptions(farms) {
    const select = el("farm");
    for (const f of farms) {
      if ([...select.options].some((o) => o.value === f)) continue;
      const o = document.createElement("option");
      o.value = f;
      o.textContent = "farm " + f;
      select.appendChild(o);
    }
    select.value = state.farm;
  }

  function updateServer(sv) {
    addFarmOptions(sv.farms.map((f) => f.farm));
    const list = el("farms");
    list.replaceChildren();
    for (const f of sv.farms) {
      const li = document.createElement("li");
      const calls = f.calls ? ", " + f.calls + " distress call(s)" : "";
      const silent = f.silent ? " — SILENT" + (f.status_age_s === null ? "" : " for " + Math.round(f.status_age_s) + " s") : "";
      li.textContent = f.farm + ": round " + (f.round ?? "–") + ", " + (f.resolved ?? "–") + "/" +
        (f.total ?? "–") + ", " + f.flying + "/" + f.aups + " AUPs flying" +
        (f.lost ? ", " + f.lost + " lost" : "") + calls + (f.protect ? ", protective landing" : "") + silent;
      if (f.silent || f.lost || f.calls) li.className = "bad";
      if (f.farm === state.farm) li.classList.add("current");
      list.appendChild(li);
    }
    const warn = el("separation");
    warn.replaceChildren();
    for (const c of sv.separation) {
      const li = document.createElement("li");
      li.textContent = "SEPARATION: " + c.farm_a + " AUP " + c.sysid_a + " and " + c.farm_b +
        " AUP " + c.sysid_b + " " + c.distance_m.toFixed(1) + " m apart (under " + sv.separation_m + " m)";
      warn.appendChild(li);
    }
    const seen = new Set();
    for (const n of sv.neighbours) {
      const key = n.farm + ":" + n.sysid;
      seen.add(key);
      const ll = [n.lat_deg, n.lon_deg];
      if (!state.neighbours[key]) {
        state.neighbours[key] = L.marker(ll, {
          icon: L.divIcon({ className: "neighbour-icon", html: "⚠ " + escapeHtml(key), iconSize: [70, 20] }),
          title: "farm " + n.farm + " AUP " + n.sysid,
        }).addTo(map);
      } else {
        state.neighbours[key].setLatLng(ll);
      }
    }
    for (const key of Object.keys(state.neighbours)) {
      if (!seen.has(key)) { state.neighbours[key].remove(); delete state.neighbours[key]; }
    }
  }

  let retryMs = 500;

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const url = new URL(state.base + "api/live", location.href);
    const ws = new WebSocket(proto + "//" + url.host + url.pathname);
    ws.onopen = () => { el("conn").className = "conn up"; retryMs = 500; };
    ws.onmessage = (m) => {
      const doc = JSON.parse(m.data);
      if (doc.type === "status") onStatus(doc.status);
      else if (doc.type === "events") addEvents(doc.events);
    };
    ws.onclose = () => {
      el("conn").className = "conn down";
      setTimeout(connect, retryMs);
      retryMs = Math.min(retryMs * 2, 10000);
    };
  }

  function setUpControls(config) {
    const token = el("token");
    token.value = sessionStorage.getItem("haucs-token") || "";
    token.addEventListener("change", () => sessionStorage.setItem("haucs-token", token.value));
    if (!config.commands) {
      for (const b of document.querySelectorAll("#controls button")) b.disabled = true;
      el("token-row").hidden = true;
      el("reply").textContent = "read-only: this station has no command token (http_token_file)";
      return;
    }
    for (const b of document.querySelectorAll("#controls button")) {
      b.addEventListener("click", () => send(b.dataset.command));
    }
  }

  async function send(command) {
    const reply = el("reply");
    const sysid = el("target").value;
    const body = { command: command };
    if (sysid) body.sysid = parseInt(sysid, 10);
    if (!el("token").value) {
      reply.className = "error";
      reply.textContent = "enter the station's command token first";
      return;
    }
    reply.className = "";
    reply.textContent = command + "…";
    try {
      const r = await fetch(state.base + "api/commands", {
        method: "POST",
        headers: { "Content-Type": "application/json", Authorization: "Bearer " + el("token").value },
        body: JSON.stringify(body),
      });
      const doc = await r.json();
      if (!r.ok) {
        reply.className = "error";
        reply.textContent = doc.error || "HTTP " + r.status;
        return;
      }
      reply.textContent = command + ": " + Object.entries(doc.result).map(([k, v]) => k + " " + v).join("; ");
    } catch (err) {
      reply.className = "error";
      reply.textContent = command + " not sent: " + err.message;
    }
  }

  async function loadPlan() {
    for (;;) {
      try { return await getJson(state.base + "api/plan.geojson"); }
      catch (err) { await new Promise((r) => setTimeout(r, 1000)); }
    }
  }

  async function start() {
    el("toggle").addEventListener("click", () => {
      const p = el("panel");
      p.classList.toggle("collapsed");
      el("toggle").setAttribute("aria-expanded", String(!p.classList.contains("collapsed")));
    });
    let config = await getJson("api/config");
    while (config.farms !== undefined && config.farms.length === 0) {
      el("summary").textContent = "no station has reported to this server yet";
      await new Promise((r) => setTimeout(r, 2000));
      config = await getJson("api/config");
    }
    if (config.farms !== undefined) chooseFarm(config.farms);
    state.config = config;
    makeMap(config);
    setUpControls(config);
    drawPlan(await loadPlan());
    connect();
    state.ready = true;
  }

  start().catch((err) => { el("summary").textContent = "failed: " + err.message; console.error(err); });
})();
