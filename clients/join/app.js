// The join page: the code (from the link's #code=… or typed) and where to watch; then the Cardboard, workstation or headset
// page joins with it (the code travels in the fragment, never to a server log).
const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.hash.slice(1));
const phone = matchMedia("(pointer: coarse)").matches && Math.min(screen.width, screen.height) < 900;

$("code").value = params.get("code") ?? "";
$(phone ? "as-cardboard" : "as-workstation").checked = true;
history.replaceState(null, "", location.pathname);
$("join-form").onsubmit = (e) => {
  e.preventDefault();
  const code = $("code").value.trim();
  if (!code) return;
  const client = document.querySelector("input[name=client]:checked")?.value ?? "workstation";
  location.assign(`/${client}#join=${encodeURIComponent(code)}`);
};
if ($("code").value) $("join").focus();
