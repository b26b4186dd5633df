// The chapter page's script, inlined at build time. Progressive enhancement only: the
// document is complete without it (a static poster stands in for the replay).
(function () {
  "use strict";
  var dataEl = document.getElementById("replay-data");
  if (!dataEl) return;
  var data = JSON.parse(dataEl.textContent);
  function $(id) { return document.getElementById(id); }
  var path = $("replay-path"), ghost = $("replay-ghost"), tip = $("replay-tip"),
      scrub = $("replay-scrubber"), readout = $("replay-readout"),
      bClone = $("replay-toggle-clone"), bBroken = $("replay-toggle-broken"), play = $("replay-play");
  var which = "clone", timer = null, last = data.frames - 1;
  function frame() {
    var f = parseInt(scrub.value, 10);
    return isNaN(f) ? last : Math.max(0, Math.min(last, f));
  }
  function draw() {
    var r = data.rollouts[which], other = data.rollouts[which === "clone" ? "broken" : "clone"];
    path.setAttribute("d", r.d);
    ghost.setAttribute("d", other.d);
    path.setAttribute("class", "replay-path " + which);
    tip.setAttribute("class", "replay-tip " + which);
    var f = frame(), p = r.pts[f], d = r.dist[f];
    tip.setAttribute("cx", p[0]);
    tip.setAttribute("cy", p[1]);
    var text = r.label + ", frame " + f + " of " + last + " (t = " + (f / data.hz).toFixed(1) +
      " s): tip " + d.toFixed(3) + " m from the box, " + (d < data.tol ? "inside" : "outside") +
      " the " + data.tol.toFixed(2) + " m tolerance";
    readout.textContent = text;
    scrub.setAttribute("aria-valuetext", text);
    bClone.setAttribute("aria-pressed", String(which === "clone"));
    bBroken.setAttribute("aria-pressed", String(which === "broken"));
  }
  function stop() {
    if (timer !== null) { clearInterval(timer); timer = null; play.textContent = "Play"; }
  }
  bClone.addEventListener("click", function () { which = "clone"; draw(); });
  bBroken.addEventListener("click", function () { which = "broken"; draw(); });
  scrub.addEventListener("input", function () { stop(); draw(); });
  play.addEventListener("click", function () {
    if (timer !== null) { stop(); return; }
    if (frame() >= last) scrub.value = 0;
    play.textContent = "Pause";
    draw();
    // Real time: one frame per control step.
    timer = setInterval(function () {
      if (frame() >= last) { stop(); return; }
      scrub.value = frame() + 1;
      draw();
    }, 1000 / data.hz);
  });
  draw();
})();
