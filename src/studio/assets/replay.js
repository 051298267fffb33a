// sonotree studio, the replay page: a recorded run's timeline. Moving the
// slider (or clicking a guard event) asks the studio what had happened by
// that moment: the tree's statuses (by node path, drawn on the recorded
// procedure's tree), the newest B-mode frame, the contact force and the
// last events. GETs carry the token in their URL, as every link does.
"use strict";
(function () {
  const rec = document.body.dataset.rec;
  const token = document.querySelector('meta[name="studio-token"]').content;
  const data = JSON.parse(document.getElementById("replay-data").textContent);
  const slider = document.getElementById("t");
  const at = document.getElementById("at");
  const treeBox = document.getElementById("tree");
  const frame = document.getElementById("frame");
  const force = document.getElementById("force");
  const events = document.getElementById("events");
  const guards = document.getElementById("guards");
  const q = (path, params) =>
    path + "?rec=" + encodeURIComponent(rec) + "&token=" + encodeURIComponent(token) + (params || "");

  const o = data.outline;
  slider.max = o.duration_s;
  document.getElementById("note").textContent =
    (o.damage ? "the file ends early: " + o.damage + "; " : "") + o.frames + " B-mode frames, " + o.duration_s.toFixed(3) + " s";

  function el(tag, cls, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }

  // The recorded procedure's tree: kind and name per node, its status as a class.
  function nodeItem(n) {
    const li = el("li", "node k-" + n.kind);
    li.dataset.path = n.path;
    li.dataset.name = n.name;
    const line = el("div", "line");
    if (n.role) line.append(el("span", "role", n.role), " ");
    line.append(el("span", "kind", n.kind));
    if (n.name !== n.kind) line.append(" ", el("span", "name", n.name));
    li.append(line);
    if (n.children.length) {
      const ul = el("ul");
      ul.append(...n.children.map(nodeItem));
      li.append(ul);
    }
    return li;
  }
  if (data.tree) {
    const ul = el("ul");
    ul.append(...data.tree.guards.map((g) => nodeItem(Object.assign({}, g.condition, { role: g.name }))), nodeItem(data.tree.root));
    treeBox.append(ul);
  } else {
    treeBox.textContent = "the recorded procedure does not check here: no tree to draw";
  }

  for (const [t, text] of o.guard_events) {
    const li = el("li");
    const b = el("button", "jump", "t = " + t.toFixed(3) + " s");
    b.addEventListener("click", () => {
      slider.value = t;
      show(t);
    });
    li.append(b, " ", text);
    guards.append(li);
  }
  if (o.guard_events.length === 0) guards.append(el("li", "", "none"));

  let asked = 0;
  let frameIndex = -1;
  function show(t) {
    const n = ++asked;
    fetch(q("/api/replay/at", "&t=" + t))
      .then((r) => r.json())
      .then((m) => {
        if (n !== asked) return; // a newer moment is asked for
        at.textContent = "t = " + m.t_s.toFixed(3) + " s";
        at.dataset.t = m.t_s;
        for (const li of treeBox.querySelectorAll("li[data-path]")) {
          const s = m.statuses[li.dataset.path] || "idle";
          for (const c of ["st-idle", "st-running", "st-success", "st-failure"]) li.classList.toggle(c, c === "st-" + s);
        }
        force.textContent = m.force_n === null ? "no force reading yet" : "contact force " + m.force_n.toFixed(2) + " N";
        events.replaceChildren(...m.events.map(([et, text]) => el("li", "", et.toFixed(3) + " s: " + text)));
        if (m.frame && m.frame[0] !== frameIndex) {
          frameIndex = m.frame[0];
          frame.src = q("/api/replay/frame.png", "&i=" + frameIndex);
          frame.hidden = false;
          frame.dataset.index = frameIndex;
        }
      });
  }
  slider.addEventListener("input", () => show(Number(slider.value)));
  show(0);
})();
