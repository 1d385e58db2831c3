#include "tools/synth/meshes.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <numbers>

#include "tools/synth/noise.h"
#include "tools/synth/random.h"
#include "tools/synth/textures.h"

namespace retrace::tools::synth {
namespace {

using Eigen::Vector2f;
using Eigen::Vector3f;
using Color = Eigen::Vector3f;  // albedo multiplier, 1.0 = texture as is

constexpr float kPi = std::numbers::pi_v<float>;

std::uint8_t color_byte(float x) { return static_cast<std::uint8_t>(std::clamp(x * 128.0f, 0.0f, 255.0f)); }

struct Icosphere {
  std::vector<Vector3f> points;
  std::vector<std::array<std::uint32_t, 3>> faces;
};

Icosphere make_icosphere(int subdivisions) {
  const float t = (1.0f + std::sqrt(5.0f)) / 2.0f;
  Icosphere s;
  s.points = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0}, {0, -1, t}, {0, 1, t},
              {0, -1, -t}, {0, 1, -t}, {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
  for (auto& p : s.points) p.normalize();
  s.faces = {{0, 11, 5}, {0, 5, 1}, {0, 1, 7}, {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
             {11, 10, 2}, {10, 7, 6}, {7, 1, 8}, {3, 9, 4}, {3, 4, 2}, {3, 2, 6}, {3, 6, 8},
             {3, 8, 9}, {4, 9, 5}, {2, 4, 11}, {6, 2, 10}, {8, 6, 7}, {9, 8, 1}};
  for (int level = 0; level < subdivisions; ++level) {
    std::map<std::pair<std::uint32_t, std::uint32_t>, std::uint32_t> cache;
    auto middle = [&](std::uint32_t a, std::uint32_t b) {
      const auto key = std::minmax(a, b);
      auto it = cache.find(key);
      if (it != cache.end()) return it->second;
      s.points.push_back((s.points[a] + s.points[b]).normalized());
      const auto index = static_cast<std::uint32_t>(s.points.size() - 1);
      cache.emplace(key, index);
      return index;
    };
    std::vector<std::array<std::uint32_t, 3>> faces;
    for (const auto& f : s.faces) {
      const std::uint32_t a = middle(f[0], f[1]), b = middle(f[1], f[2]), c = middle(f[2], f[0]);
      faces.push_back({f[0], a, c});
      faces.push_back({f[1], b, a});
      faces.push_back({f[2], c, b});
      faces.push_back({a, b, c});
    }
    s.faces = std::move(faces);
  }
  return s;
}

const Icosphere& icosphere(int subdivisions) {
  static const Icosphere spheres[4] = {make_icosphere(0), make_icosphere(1), make_icosphere(2), make_icosphere(3)};
  return spheres[std::clamp(subdivisions, 0, 3)];
}

// Two unit vectors perpendicular to `axis` (and to each other).
std::pair<Vector3f, Vector3f> perpendiculars(const Vector3f& axis) {
  const Vector3f a = axis.normalized();
  const Vector3f helper = std::abs(a.z()) < 0.9f ? Vector3f::UnitZ() : Vector3f::UnitX();
  const Vector3f u = helper.cross(a).normalized();
  return {u, a.cross(u)};
}

class Builder {
 public:
  explicit Builder(Mesh& mesh) : m_(mesh) {}

  void material(int layer, const Color& color, float shadow = 1.0f, float wrap = 0.0f) {
    layer_ = static_cast<float>(layer);
    color_ = color;
    shadow_ = shadow;
    wrap_ = wrap;
  }
  void color(const Color& c) { color_ = c; }

  std::uint32_t vertex(const Vector3f& p, const Vector3f& n, const Vector2f& uv) {
    Vertex v{};
    v.pos[0] = p.x(), v.pos[1] = p.y(), v.pos[2] = p.z();
    const Vector3f nn = n.normalized();
    v.normal[0] = nn.x(), v.normal[1] = nn.y(), v.normal[2] = nn.z();
    v.uv[0] = uv.x(), v.uv[1] = uv.y();
    v.color[0] = color_byte(color_.x());
    v.color[1] = color_byte(color_.y());
    v.color[2] = color_byte(color_.z());
    v.color[3] = static_cast<std::uint8_t>(std::clamp(shadow_, 0.0f, 1.0f) * 255.0f);
    v.layer = layer_;
    v.wrap = wrap_;
    m_.vertices.push_back(v);
    return static_cast<std::uint32_t>(m_.vertices.size() - 1);
  }
  void tri(std::uint32_t a, std::uint32_t b, std::uint32_t c) { m_.indices.insert(m_.indices.end(), {a, b, c}); }
  // Counter-clockwise seen from the front.
  void quad(std::uint32_t a, std::uint32_t b, std::uint32_t c, std::uint32_t d) {
    tri(a, b, c);
    tri(a, c, d);
  }
  std::size_t mark() const { return m_.vertices.size(); }
  // Multiplies the colour of the vertices added since `from` by f(vertex).
  template <typename F>
  void shade_since(std::size_t from, F f) {
    for (std::size_t i = from; i < m_.vertices.size(); ++i) {
      Vertex& v = m_.vertices[i];
      const Color k = f(v);
      for (int c = 0; c < 3; ++c) v.color[c] = static_cast<std::uint8_t>(std::clamp(v.color[c] * k[c], 0.0f, 255.0f));
    }
  }

  // A truncated cone between two points; colours may differ at the two ends.
  void cylinder(const Vector3f& base, const Vector3f& top, float r0, float r1, int segments, float v_per_unit,
                const Color& c0, const Color& c1, bool cap_top = false, bool cap_bottom = false, int cap_layer = -1) {
    const Vector3f axis = top - base;
    const auto [u, w] = perpendiculars(axis);
    const float length = axis.norm();
    const float slope = (r0 - r1) / std::max(length, 1e-6f);
    const std::uint32_t first = static_cast<std::uint32_t>(m_.vertices.size());
    for (int i = 0; i <= segments; ++i) {
      const float a = 2.0f * kPi * static_cast<float>(i) / static_cast<float>(segments);
      const Vector3f radial = std::cos(a) * u + std::sin(a) * w;
      const Vector3f n = radial + slope * axis.normalized();
      color_ = c0;
      vertex(base + r0 * radial, n, {static_cast<float>(i) / static_cast<float>(segments), 0.0f});
      color_ = c1;
      vertex(top + r1 * radial, n, {static_cast<float>(i) / static_cast<float>(segments), length * v_per_unit});
    }
    for (int i = 0; i < segments; ++i) {
      const std::uint32_t a = first + 2 * static_cast<std::uint32_t>(i);
      quad(a, a + 2, a + 3, a + 1);
    }
    const float saved_layer = layer_;
    if (cap_layer >= 0) layer_ = static_cast<float>(cap_layer);
    if (cap_top) disc(top, axis.normalized(), u, w, r1, segments, c1);
    if (cap_bottom) disc(base, -axis.normalized(), w, u, r0, segments, c0);
    layer_ = saved_layer;
  }

  // A disc facing `normal`, with uv mapped radially (for the end-grain texture).
  void disc(const Vector3f& centre, const Vector3f& normal, const Vector3f& u, const Vector3f& w, float r, int segments,
            const Color& c) {
    color_ = c;
    const std::uint32_t mid = vertex(centre, normal, {0.5f, 0.5f});
    const std::uint32_t first = static_cast<std::uint32_t>(m_.vertices.size());
    for (int i = 0; i < segments; ++i) {
      const float a = 2.0f * kPi * static_cast<float>(i) / static_cast<float>(segments);
      vertex(centre + r * (std::cos(a) * u + std::sin(a) * w), normal, {0.5f + 0.48f * std::cos(a), 0.5f + 0.48f * std::sin(a)});
    }
    for (int i = 0; i < segments; ++i) {
      tri(mid, first + static_cast<std::uint32_t>(i), first + static_cast<std::uint32_t>((i + 1) % segments));
    }
  }

  // An axis-aligned box; uv in metres times uv_scale on every face.
  void box(const Vector3f& lo, const Vector3f& hi, float uv_scale = 1.0f) {
    const Vector3f c[8] = {{lo.x(), lo.y(), lo.z()}, {hi.x(), lo.y(), lo.z()}, {hi.x(), hi.y(), lo.z()},
                           {lo.x(), hi.y(), lo.z()}, {lo.x(), lo.y(), hi.z()}, {hi.x(), lo.y(), hi.z()},
                           {hi.x(), hi.y(), hi.z()}, {lo.x(), hi.y(), hi.z()}};
    face(c[0], c[1], c[5], c[4], -Vector3f::UnitY(), uv_scale);  // -y
    face(c[1], c[2], c[6], c[5], Vector3f::UnitX(), uv_scale);   // +x
    face(c[2], c[3], c[7], c[6], Vector3f::UnitY(), uv_scale);   // +y
    face(c[3], c[0], c[4], c[7], -Vector3f::UnitX(), uv_scale);  // -x
    face(c[4], c[5], c[6], c[7], Vector3f::UnitZ(), uv_scale);   // top
    face(c[3], c[2], c[1], c[0], -Vector3f::UnitZ(), uv_scale);  // bottom
  }

  // A planar quad a-b-c-d (counter-clockwise from the front), uv by edge lengths.
  void face(const Vector3f& a, const Vector3f& b, const Vector3f& c, const Vector3f& d, const Vector3f& n,
            float uv_scale = 1.0f) {
    const float w = (b - a).norm() * uv_scale, h = (d - a).norm() * uv_scale;
    const std::uint32_t i0 = vertex(a, n, {0, 0}), i1 = vertex(b, n, {w, 0}), i2 = vertex(c, n, {w, h}),
                        i3 = vertex(d, n, {0, h});
    quad(i0, i1, i2, i3);
  }
  void face_uv(const Vector3f& a, const Vector3f& b, const Vector3f& c, const Vector3f& d, const Vector3f& n,
               const Vector2f& uv0, const Vector2f& uv1) {
    const std::uint32_t i0 = vertex(a, n, {uv0.x(), uv1.y()}), i1 = vertex(b, n, {uv1.x(), uv1.y()}),
                        i2 = vertex(c, n, {uv1.x(), uv0.y()}), i3 = vertex(d, n, {uv0.x(), uv0.y()});
    quad(i0, i1, i2, i3);
  }

  // A lumpy ellipsoid: an icosphere displaced by noise. Normals from the displaced shape.
  void blob(const Vector3f& centre, const Vector3f& radii, int subdivisions, float roughness, std::uint32_t seed,
            float uv_scale = 2.0f, float flatten_below = -2.0f) {
    const Icosphere& s = icosphere(subdivisions);
    std::vector<Vector3f> p(s.points.size());
    for (std::size_t i = 0; i < s.points.size(); ++i) {
      const Vector3f d = s.points[i];
      const float n = value_noise(d.x() * 1.7f + d.z() * 1.1f + 3.0f, d.y() * 1.7f - d.z() * 0.9f + 1.0f, seed);
      Vector3f q = d * (1.0f + roughness * n);
      q.z() = std::max(q.z(), flatten_below);
      p[i] = centre + q.cwiseProduct(radii);
    }
    std::vector<Vector3f> normals(p.size(), Vector3f::Zero());
    for (const auto& f : s.faces) {
      const Vector3f n = (p[f[1]] - p[f[0]]).cross(p[f[2]] - p[f[0]]);
      for (auto i : f) normals[i] += n;
    }
    const std::uint32_t first = static_cast<std::uint32_t>(m_.vertices.size());
    for (std::size_t i = 0; i < p.size(); ++i) {
      const Vector3f d = s.points[i];
      vertex(p[i], normals[i], {uv_scale * (std::atan2(d.y(), d.x()) / (2 * kPi) + 0.5f), uv_scale * (d.z() * 0.5f + 0.5f)});
    }
    for (const auto& f : s.faces) tri(first + f[0], first + f[1], first + f[2]);
  }

 private:
  Mesh& m_;
  float layer_ = kTexPlain;
  Color color_ = Color::Ones();
  float shadow_ = 1.0f;
  float wrap_ = 0.0f;
};

// ---------------------------------------------------------------------------------------------- trees

void spruce(Mesh& mesh, int variant, int lod, Rng rng) {
  Builder b(mesh);
  const int layers_by_variant[3] = {9, 11, 13};
  const float crown_base[3] = {0.16f, 0.08f, 0.24f};
  const float radius[3] = {0.14f, 0.125f, 0.155f};
  // LOD 1 keeps the silhouette (fewer, taller layers) and drops the underside, which only shows close up.
  const int layers = lod == 0 ? layers_by_variant[variant] : (layers_by_variant[variant] + 2) / 3;
  const int segments = lod == 0 ? 8 : 6;
  b.material(kTexSpruceBark, Color(1.0f, 0.95f, 0.9f), 1.0f);
  b.cylinder({0, 0, -0.02f}, {0, 0, 0.9f}, 0.012f, 0.002f, lod == 0 ? 6 : 4, 6.0f, Color(0.8f, 0.75f, 0.7f), Color(1, 1, 1));
  const float base = crown_base[variant];
  const float layer_height = (1.0f - base) / static_cast<float>(layers) * 2.3f;
  for (int i = 0; i < layers; ++i) {
    const float t = static_cast<float>(i) / static_cast<float>(layers - 1);
    const float z = base + (0.97f - base - layer_height * 0.55f) * std::pow(t, 0.92f);
    const float r = radius[variant] * std::pow(1.0f - 0.93f * t, 0.9f) * static_cast<float>(rng.uniform(0.88, 1.12)) + 0.012f;
    const float apex_z = std::min(1.0f, z + layer_height * (1.15f - 0.25f * t));
    const float droop = 0.45f * r;
    const float offset = static_cast<float>(rng.uniform(0, 2 * kPi));
    const float light = 0.72f + 0.32f * t;  // the lower crown is in its own shade
    b.material(kTexSpruceNeedles, Color::Constant(light * 1.05f), 0.35f, 0.55f);
    const std::uint32_t apex = b.vertex({0, 0, apex_z}, {0, 0, 1}, {0.5f, apex_z * 6.0f});
    std::vector<Vector3f> ring;
    for (int k = 0; k < segments; ++k) {
      const float a = offset + 2 * kPi * static_cast<float>(k) / static_cast<float>(segments);
      const float rr = r * (k % 2 == 0 ? 1.0f : 0.78f) * static_cast<float>(rng.uniform(0.9, 1.1));
      ring.emplace_back(rr * std::cos(a), rr * std::sin(a), z - droop * rr / r + 0.1f * droop);
    }
    b.color(Color::Constant(light * 0.72f));
    const std::uint32_t first = static_cast<std::uint32_t>(mesh.vertices.size());
    for (int k = 0; k <= segments; ++k) {
      const Vector3f& p = ring[static_cast<std::size_t>(k % segments)];
      const Vector3f radial = Vector3f(p.x(), p.y(), 0).normalized();
      const Vector3f n = radial * (apex_z - p.z()) + Vector3f(0, 0, 1) * p.head<2>().norm() + Vector3f(0, 0, 0.2f);
      b.vertex(p, n, {static_cast<float>(k) / static_cast<float>(segments) * 2.0f, p.z() * 6.0f});
    }
    for (int k = 0; k < segments; ++k) b.tri(apex, first + static_cast<std::uint32_t>(k), first + static_cast<std::uint32_t>(k) + 1);
    // The underside, dark: seen from the road when the lowest layers hang above the camera.
    if (lod > 0) continue;
    b.color(Color::Constant(0.32f));
    const std::uint32_t under = b.vertex({0, 0, z + 0.35f * layer_height}, {0, 0, -1}, {0.5f, 0.5f});
    const std::uint32_t first_under = static_cast<std::uint32_t>(mesh.vertices.size());
    for (int k = 0; k < segments; ++k) {
      const Vector3f& p = ring[static_cast<std::size_t>(k)];
      b.vertex(p, Vector3f(p.x(), p.y(), 0).normalized() * 0.4f + Vector3f(0, 0, -1), {static_cast<float>(k) * 0.3f, 0.0f});
    }
    for (int k = 0; k < segments; ++k) {
      b.tri(under, first_under + static_cast<std::uint32_t>((k + 1) % segments), first_under + static_cast<std::uint32_t>(k));
    }
  }
}

void pine(Mesh& mesh, int variant, int lod, Rng rng) {
  Builder b(mesh);
  const Vector3f lean(static_cast<float>(rng.uniform(-0.03, 0.03)), static_cast<float>(rng.uniform(-0.03, 0.03)), 0);
  const Vector3f mid = Vector3f(0, 0, 0.45f) + 0.5f * lean;
  const Vector3f top = Vector3f(0, 0, 0.88f) + lean;
  const int seg = lod == 0 ? 7 : 5;
  b.material(kTexPineBark, Color(0.85f, 0.8f, 0.75f), 1.0f);
  b.cylinder({0, 0, -0.02f}, mid, 0.014f, 0.010f, seg, 5.0f, Color(0.7f, 0.66f, 0.62f), Color(1.05f, 0.85f, 0.7f));
  b.cylinder(mid, top, 0.010f, 0.004f, seg, 5.0f, Color(1.05f, 0.85f, 0.7f), Color(1.35f, 0.85f, 0.55f));
  const int blobs_by_variant[3] = {4, 5, 3};
  const int blobs = lod == 0 ? blobs_by_variant[variant] : 2;
  for (int i = 0; i < blobs; ++i) {
    const float a = static_cast<float>(rng.uniform(0, 2 * kPi));
    const float d = static_cast<float>(rng.uniform(0.02, 0.09));
    const float z = static_cast<float>(rng.uniform(0.72, 0.95));
    const Vector3f c = Vector3f(d * std::cos(a), d * std::sin(a), z) + lean * (z / 0.88f);
    const float grow = lod == 0 ? 1.0f : 1.35f;  // fewer, bigger clumps far away
    const Vector3f radii(grow * static_cast<float>(rng.uniform(0.07, 0.105)), grow * static_cast<float>(rng.uniform(0.07, 0.105)),
                         static_cast<float>(rng.uniform(0.045, 0.065)));
    if (lod == 0) {  // a branch to each clump
      b.material(kTexPineBark, Color(1.3f, 0.85f, 0.6f), 0.3f);
      const Vector3f from = Vector3f(0, 0, z - 0.05f) + lean * ((z - 0.05f) / 0.88f);
      b.cylinder(from, c, 0.004f, 0.002f, 4, 5.0f, Color(1.2f, 0.8f, 0.6f), Color(1.2f, 0.8f, 0.6f));
    }
    b.material(kTexPineNeedles, Color::Ones(), 0.3f, 0.5f);
    const std::size_t from = b.mark();
    b.blob(c, radii, lod == 0 ? 1 : 0, 0.35f, rng.next_u32(), 3.0f);
    b.shade_since(from, [&](const Vertex& v) { return Color::Constant(0.62f + 0.45f * std::max(0.0f, v.normal[2] * 0.5f + 0.5f)); });
  }
}

void birch(Mesh& mesh, int variant, int lod, Rng rng) {
  Builder b(mesh);
  Vector3f p0(0, 0, -0.02f);
  const int seg = lod == 0 ? 7 : 5;
  const float zs[4] = {0.0f, 0.28f, 0.55f, 0.82f};
  const float rs[4] = {0.012f, 0.009f, 0.0065f, 0.003f};
  b.material(kTexBirchBark, Color::Ones(), 1.0f);
  for (int i = 1; i < 4; ++i) {
    const Vector3f p1(p0.x() + static_cast<float>(rng.uniform(-0.02, 0.02)), p0.y() + static_cast<float>(rng.uniform(-0.02, 0.02)), zs[i]);
    const Color c0 = i == 1 ? Color(0.55f, 0.55f, 0.55f) : Color::Ones();
    b.cylinder(p0, p1, rs[i - 1], rs[i], seg, 5.0f, c0, Color::Ones());
    p0 = p1;
  }
  const int blobs_by_variant[3] = {5, 6, 5};
  const int blobs = lod == 0 ? blobs_by_variant[variant] : 3;
  for (int i = 0; i < blobs; ++i) {
    const float z = static_cast<float>(rng.uniform(0.42, 0.9));
    const float spread = 0.11f * (1.0f - std::abs(z - 0.62f) * 1.4f);
    const float a = static_cast<float>(rng.uniform(0, 2 * kPi));
    const float d = static_cast<float>(rng.uniform(0.0, spread));
    const Vector3f c(d * std::cos(a), d * std::sin(a), z);
    const float r = static_cast<float>(rng.uniform(0.085, 0.12)) * (lod == 0 ? 1.0f : 1.3f);
    if (lod == 0 && i % 2 == 0) {
      b.material(kTexBirchBark, Color(0.8f, 0.8f, 0.8f), 0.3f);
      b.cylinder(Vector3f(0, 0, z - 0.08f), c, 0.004f, 0.0015f, 4, 5.0f, Color(0.8f, 0.8f, 0.8f), Color(0.5f, 0.45f, 0.4f));
    }
    b.material(kTexBirchLeaves, Color::Ones(), 0.3f, 0.6f);
    const std::size_t from = b.mark();
    b.blob(c, Vector3f(r, r, r * 1.3f), lod == 0 ? 1 : 0, 0.3f, rng.next_u32(), 3.0f);
    b.shade_since(from, [&](const Vertex& v) { return Color::Constant(0.6f + 0.45f * std::max(0.0f, v.normal[2] * 0.5f + 0.5f)); });
  }
}

// ----------------------------------------------------------------------------------------- undergrowth

void bush(Mesh& mesh, int variant, Rng rng) {
  Builder b(mesh);
  if (variant == 0) {  // a leafy bush
    for (int i = 0; i < 3; ++i) {
      const float a = static_cast<float>(rng.uniform(0, 2 * kPi));
      const float d = static_cast<float>(rng.uniform(0.05, 0.3));
      const Vector3f c(d * std::cos(a), d * std::sin(a), static_cast<float>(rng.uniform(0.3, 0.55)));
      const float r = static_cast<float>(rng.uniform(0.28, 0.42));
      b.material(kTexBirchLeaves, Color(0.7f, 0.8f, 0.65f), 1.0f, 0.5f);
      const std::size_t from = b.mark();
      b.blob(c, Vector3f(r, r, r * 0.8f), 0, 0.35f, rng.next_u32(), 2.0f, -0.5f);
      b.shade_since(from, [&](const Vertex& v) { return Color::Constant(0.6f + 0.45f * (v.normal[2] * 0.5f + 0.5f)); });
    }
  } else {  // a juniper: narrow, tall, blue-green
    for (int i = 0; i < 2; ++i) {
      const float a = static_cast<float>(rng.uniform(0, 2 * kPi));
      const float d = static_cast<float>(rng.uniform(0.0, 0.12));
      const float h = static_cast<float>(rng.uniform(0.45, 0.7));
      const Vector3f c(d * std::cos(a), d * std::sin(a), h);
      b.material(kTexSpruceNeedles, Color(1.0f, 1.15f, 1.2f), 1.0f, 0.5f);
      const std::size_t from = b.mark();
      b.blob(c, Vector3f(0.2f, 0.2f, h), 0, 0.3f, rng.next_u32(), 2.0f);
      b.shade_since(from, [&](const Vertex& v) { return Color::Constant(0.65f + 0.4f * (v.normal[2] * 0.5f + 0.5f)); });
    }
  }
}

void fern(Mesh& mesh, int variant, Rng rng) {
  Builder b(mesh);
  mesh.double_sided = true;
  const int fronds = variant == 0 ? 8 : 6;
  const float length = variant == 0 ? 0.55f : 0.75f;
  b.material(kTexFern, Color::Ones(), 1.0f, 0.6f);
  for (int i = 0; i < fronds; ++i) {
    const float a = 2 * kPi * (static_cast<float>(i) + static_cast<float>(rng.uniform(-0.3, 0.3))) / static_cast<float>(fronds);
    const Vector3f dir(std::cos(a), std::sin(a), 0);
    const Vector3f side(-dir.y(), dir.x(), 0);
    const float rise = static_cast<float>(rng.uniform(0.9, 1.3));
    const int steps = 3;
    std::uint32_t prev_l = 0, prev_r = 0;
    for (int k = 0; k <= steps; ++k) {
      const float t = static_cast<float>(k) / steps;
      const float reach = length * t;
      const float height = rise * length * (1.2f * t - 1.0f * t * t) + 0.03f;
      const float width = length * 0.16f * std::sin(kPi * std::min(1.0f, t * 1.1f + 0.05f)) + 0.005f;
      const Vector3f c = dir * reach + Vector3f(0, 0, height);
      const Vector3f n = Vector3f(0, 0, 1) + dir * (2.0f * t - 1.2f) * 0.5f;
      b.color(Color::Constant(0.75f + 0.35f * t));
      const std::uint32_t l = b.vertex(c - side * width, n, {0.0f, t});
      const std::uint32_t r = b.vertex(c + side * width, n, {1.0f, t});
      if (k > 0) b.quad(prev_l, prev_r, r, l);
      prev_l = l;
      prev_r = r;
    }
  }
}

void grass(Mesh& mesh, int variant, Rng rng) {
  Builder b(mesh);
  mesh.double_sided = true;
  const int blades = variant == 0 ? 10 : 14;
  const Color base = variant == 0 ? Color(0.28f, 0.40f, 0.14f) : Color(0.45f, 0.44f, 0.22f);
  const Color tip = variant == 0 ? Color(0.55f, 0.68f, 0.28f) : Color(0.75f, 0.68f, 0.40f);
  b.material(kTexPlain, base, 1.0f, 0.6f);
  for (int i = 0; i < blades; ++i) {
    const float a = static_cast<float>(rng.uniform(0, 2 * kPi));
    const Vector3f dir(std::cos(a), std::sin(a), 0);
    const Vector3f side(-dir.y(), dir.x(), 0);
    const float h = static_cast<float>(rng.uniform(0.55, 1.0));
    const float lean = static_cast<float>(rng.uniform(0.15, 0.45));
    const Vector3f root = dir * static_cast<float>(rng.uniform(0.0, 0.08));
    const Vector3f mid = root + dir * lean * 0.4f + Vector3f(0, 0, h * 0.6f);
    const Vector3f top = root + dir * lean + Vector3f(0, 0, h);
    const Vector3f n = Vector3f(0, 0, 1) + dir * 0.3f;
    b.color(base);
    const std::uint32_t r0 = b.vertex(root - side * 0.025f, n, {0, 0});
    const std::uint32_t r1 = b.vertex(root + side * 0.025f, n, {1, 0});
    b.color(base * 0.5f + tip * 0.5f);
    const std::uint32_t m0 = b.vertex(mid - side * 0.015f, n, {0, 0.6f});
    const std::uint32_t m1 = b.vertex(mid + side * 0.015f, n, {1, 0.6f});
    b.color(tip);
    const std::uint32_t t0 = b.vertex(top, n, {0.5f, 1.0f});
    b.quad(r0, r1, m1, m0);
    b.tri(m0, m1, t0);
  }
}

// ------------------------------------------------------------------------------------- ground objects

void rock(Mesh& mesh, Rng rng) {
  Builder b(mesh);
  b.material(kTexRock, Color::Ones(), 1.0f);
  const std::size_t from = b.mark();
  b.blob({0, 0, 0.35f}, {0.5f, 0.5f * static_cast<float>(rng.uniform(0.7, 1.0)), 0.6f}, 1, 0.35f, rng.next_u32(), 1.5f, -0.55f);
  // Moss on the tops.
  b.shade_since(from, [](const Vertex& v) {
    const float moss = std::clamp((v.normal[2] - 0.55f) * 3.0f, 0.0f, 1.0f);
    return Color(1.0f - 0.45f * moss, 1.0f - 0.1f * moss, 1.0f - 0.6f * moss);
  });
}

void stump(Mesh& mesh, int variant, Rng rng) {
  Builder b(mesh);
  const float r = static_cast<float>(rng.uniform(0.2, 0.28));
  const float h = variant == 0 ? 0.45f : 0.3f;
  const Color bark = variant == 0 ? Color::Ones() : Color(0.7f, 0.7f, 0.65f);
  b.material(kTexSpruceBark, bark, 1.0f);
  b.cylinder({0, 0, -0.05f}, {0, 0, 0.1f}, r * 1.35f, r * 1.05f, 8, 3.0f, bark * 0.8f, bark);
  b.cylinder({0, 0, 0.1f}, {0, 0, h}, r * 1.05f, r, 8, 3.0f, bark, bark, true, false, kTexWoodEnd);
  if (variant == 1) {  // an old stump: grey, mossy top
    b.shade_since(b.mark() - 9, [](const Vertex&) { return Color(0.55f, 0.75f, 0.45f); });
  }
}

void log_pile(Mesh& mesh, int variant, Rng rng) {
  Builder b(mesh);
  const std::vector<int> rows = variant == 0 ? std::vector<int>{5, 4, 3} : std::vector<int>{6, 5, 4, 2};
  const float r_mean = variant == 0 ? 0.15f : 0.1f;
  const float length = variant == 0 ? 4.0f : 3.0f;
  const int bark_layer = variant == 0 ? kTexSpruceBark : kTexBirchBark;
  for (std::size_t row = 0; row < rows.size(); ++row) {
    const int n = rows[row];
    for (int i = 0; i < n; ++i) {
      const float r = r_mean * static_cast<float>(rng.uniform(0.8, 1.2));
      const float y = (static_cast<float>(i) - 0.5f * static_cast<float>(n - 1)) * 2.0f * r_mean * 1.02f;
      const float z = r_mean + static_cast<float>(row) * 2.0f * r_mean * 0.87f;
      const float x0 = -0.5f * length + static_cast<float>(rng.uniform(-0.2, 0.2));
      const float x1 = 0.5f * length + static_cast<float>(rng.uniform(-0.2, 0.2));
      b.material(bark_layer, Color::Ones(), 1.0f);
      b.cylinder({x0, y, z}, {x1, y, z}, r, r * 0.95f, 7, 1.0f, Color::Ones(), Color::Ones(), true, true, kTexWoodEnd);
    }
  }
}

// ------------------------------------------------------------------------------------------ landmarks

void cabin(Mesh& mesh) {
  Builder b(mesh);
  const float hx = 2.6f, hy = 2.0f, wall = 2.3f, ridge = 3.7f, over = 0.35f;
  const Color red(0.95f, 0.2f, 0.14f), white(1.9f, 1.9f, 1.85f), dark(0.25f, 0.2f, 0.18f);
  b.material(kTexRock, Color(0.8f, 0.8f, 0.8f), 1.0f);
  b.box({-hx - 0.05f, -hy - 0.05f, -0.5f}, {hx + 0.05f, hy + 0.05f, 0.25f}, 1.0f);  // stone foundation
  b.material(kTexPlanks, red, 1.0f);
  const float uv = 1.0f / 1.6f;
  // Walls, the gable ends reaching up to the ridge.
  b.face({-hx, -hy, 0.25f}, {hx, -hy, 0.25f}, {hx, -hy, wall}, {-hx, -hy, wall}, -Vector3f::UnitY(), uv);
  b.face({hx, hy, 0.25f}, {-hx, hy, 0.25f}, {-hx, hy, wall}, {hx, hy, wall}, Vector3f::UnitY(), uv);
  for (float sx : {-1.0f, 1.0f}) {
    const Vector3f n(sx, 0, 0);
    const float x = sx * hx;
    const float y0 = -sx * hy, y1 = sx * hy;
    b.face({x, y0, 0.25f}, {x, y1, 0.25f}, {x, y1, wall}, {x, y0, wall}, n, uv);
    const std::uint32_t a = b.vertex({x, y0, wall}, n, {0, wall * uv});
    const std::uint32_t c = b.vertex({x, y1, wall}, n, {2 * hy * uv, wall * uv});
    const std::uint32_t d = b.vertex({x, 0, ridge}, n, {hy * uv, ridge * uv});
    b.tri(a, c, d);
  }
  // White corner boards and window frames, dark door and panes.
  b.material(kTexPlain, white * 0.42f, 1.0f);
  for (float sx : {-1.0f, 1.0f}) {
    for (float sy : {-1.0f, 1.0f}) {
      b.box({sx * hx - 0.08f, sy * hy - 0.08f, 0.25f}, {sx * hx + 0.08f, sy * hy + 0.08f, wall}, 1.0f);
    }
  }
  auto window = [&](const Vector3f& centre, const Vector3f& along, const Vector3f& out) {
    b.material(kTexPlain, white * 0.42f, 1.0f);
    const Vector3f up = Vector3f::UnitZ();
    const Vector3f lo = centre - 0.45f * along - 0.42f * up, hi = centre + 0.45f * along + 0.42f * up;
    b.box(lo.cwiseMin(hi) - 0.02f * out.cwiseAbs(), lo.cwiseMax(hi) + 0.06f * out.cwiseAbs(), 1.0f);
    b.material(kTexPlain, Color(0.1f, 0.12f, 0.14f), 1.0f);
    const Vector3f glo = centre - 0.36f * along - 0.34f * up + 0.065f * out;
    const Vector3f ghi = centre + 0.36f * along + 0.34f * up + 0.07f * out;
    b.box(glo.cwiseMin(ghi), glo.cwiseMax(ghi), 1.0f);
  };
  window({-1.3f, -hy, 1.4f}, Vector3f::UnitX(), -Vector3f::UnitY());
  window({1.5f, -hy, 1.4f}, Vector3f::UnitX(), -Vector3f::UnitY());
  window({hx, 0.0f, 1.4f}, Vector3f::UnitY(), Vector3f::UnitX());
  window({-hx, 0.0f, 1.4f}, Vector3f::UnitY(), -Vector3f::UnitX());
  window({0.0f, hy, 1.4f}, Vector3f::UnitX(), Vector3f::UnitY());
  b.material(kTexPlanks, dark, 1.0f);
  b.box({0.0f, -hy - 0.06f, 0.25f}, {0.9f, -hy + 0.02f, 2.05f}, 1.0f);  // door
  b.material(kTexPlain, white * 0.42f, 1.0f);
  b.box({-0.08f, -hy - 0.08f, 0.25f}, {0.98f, -hy + 0.01f, 2.12f}, 1.0f);  // door frame behind the door
  // Roof: two sloping slabs, dark corrugated metal.
  b.material(kTexRoof, Color::Ones(), 1.0f);
  const float rx = hx + over, ry = hy + over;
  const float drop = over * (ridge - wall) / hy;
  for (float sy : {-1.0f, 1.0f}) {
    const Vector3f n = Vector3f(0, sy * (ridge - wall), hy).normalized();
    const Vector3f e0(-rx, sy * ry, wall - drop), e1(rx, sy * ry, wall - drop), r0(-rx, 0, ridge), r1(rx, 0, ridge);
    if (sy < 0) b.face(e0, e1, r1, r0, n, 1.0f / 3.0f);
    else b.face(e1, e0, r0, r1, n, 1.0f / 3.0f);
    // the slab's thickness, seen from below and at the edges
    b.face(sy < 0 ? e1 : e0, sy < 0 ? e0 : e1, (sy < 0 ? e0 : e1) + Vector3f(0, 0, -0.1f), (sy < 0 ? e1 : e0) + Vector3f(0, 0, -0.1f),
           Vector3f(0, sy, 0), 1.0f);
  }
  b.material(kTexRock, Color(0.7f, 0.55f, 0.5f), 1.0f);
  b.box({1.0f, 0.5f, 2.9f}, {1.45f, 0.95f, 4.3f}, 2.0f);  // chimney
}

void sign_post(Mesh& mesh, int variant) {
  Builder b(mesh);
  b.material(kTexWeatheredWood, Color::Ones(), 1.0f);
  b.box({-0.05f, -0.05f, -0.3f}, {0.05f, 0.05f, 2.25f}, 1.0f);
  const float hx = 0.45f, hy = 0.025f, z0 = 1.55f, z1 = 2.15f;
  const Color face = variant == 0 ? Color(1.05f, 0.85f, 0.1f) : Color(0.15f, 0.35f, 0.95f);
  // Board edges and back.
  b.material(kTexWeatheredWood, Color(0.9f, 0.9f, 0.9f), 1.0f);
  b.box({-hx, 0.05f, z0}, {hx, 0.05f + 2 * hy, z1}, 2.0f);
  // The face towards -y (and for variant 0 a second face towards +y: a two-sided name board).
  b.material(kTexSign, face, 1.0f);
  b.face_uv({-hx, 0.049f, z0}, {hx, 0.049f, z0}, {hx, 0.049f, z1}, {-hx, 0.049f, z1}, -Vector3f::UnitY(), {0, 0}, {1, 1});
  if (variant == 0) {
    const float y = 0.051f + 2 * hy;
    b.face_uv({hx, y, z0}, {-hx, y, z0}, {-hx, y, z1}, {hx, y, z1}, Vector3f::UnitY(), {0, 0}, {1, 1});
  }
}

void tower(Mesh& mesh) {
  Builder b(mesh);
  const float h = 4.2f;
  b.material(kTexWeatheredWood, Color::Ones(), 1.0f);
  const Color wood = Color::Ones();
  for (float sx : {-1.0f, 1.0f}) {
    for (float sy : {-1.0f, 1.0f}) {
      b.cylinder({sx * 1.25f, sy * 1.25f, -0.3f}, {sx * 0.8f, sy * 0.8f, h}, 0.08f, 0.07f, 4, 1.0f, wood * 0.8f, wood);
    }
  }
  // Cross braces on the sides.
  for (float sy : {-1.0f, 1.0f}) {
    b.cylinder({-1.15f, sy * 1.15f, 0.4f}, {0.85f, sy * 0.85f, h - 0.3f}, 0.04f, 0.04f, 4, 1.0f, wood, wood);
    b.cylinder({1.15f, sy * 1.15f, 0.4f}, {-0.85f, sy * 0.85f, h - 0.3f}, 0.04f, 0.04f, 4, 1.0f, wood, wood);
  }
  for (float sx : {-1.0f, 1.0f}) {
    b.cylinder({sx * 1.15f, -1.15f, 0.4f}, {sx * 0.85f, 0.85f, h - 0.3f}, 0.04f, 0.04f, 4, 1.0f, wood, wood);
  }
  b.box({-1.0f, -1.0f, h}, {1.0f, 1.0f, h + 0.12f}, 1.0f);                       // platform
  b.material(kTexPlanks, Color(0.55f, 0.5f, 0.42f), 1.0f);
  b.box({-0.8f, -0.8f, h + 0.12f}, {0.8f, 0.8f, h + 0.9f}, 1.0f / 1.2f);       // lower cabin walls
  b.box({-0.8f, -0.8f, h + 1.35f}, {0.8f, 0.8f, h + 1.6f}, 1.0f / 1.2f);       // above the opening
  for (float sx : {-1.0f, 1.0f}) {
    for (float sy : {-1.0f, 1.0f}) {
      b.box({sx * 0.8f - 0.06f * (sx + 1), sy * 0.8f - 0.06f * (sy + 1), h + 0.9f}, {sx * 0.8f + 0.06f * (1 - sx), sy * 0.8f + 0.06f * (1 - sy), h + 1.35f}, 1.0f);
    }
  }
  b.material(kTexPlain, Color(0.08f, 0.08f, 0.08f), 1.0f);
  b.box({-0.7f, -0.7f, h + 0.9f}, {0.7f, 0.7f, h + 1.35f}, 1.0f);             // the dark inside
  b.material(kTexRoof, Color(0.8f, 0.8f, 0.8f), 1.0f);
  const Vector3f a(-1.0f, -1.0f, h + 1.85f), c(1.0f, -1.0f, h + 1.6f), d(1.0f, 1.0f, h + 1.6f), e(-1.0f, 1.0f, h + 1.85f);
  const Vector3f n = (c - a).cross(e - a).normalized();
  b.face(a, c, d, e, n, 1.0f / 2.0f);
  b.face(a + Vector3f(0, 0, -0.08f), e + Vector3f(0, 0, -0.08f), d + Vector3f(0, 0, -0.08f), c + Vector3f(0, 0, -0.08f), -n, 1.0f);
  b.material(kTexPlanks, Color(0.55f, 0.5f, 0.42f), 1.0f);
  b.box({-0.8f, -0.8f, h + 1.6f}, {0.8f, 0.8f, h + 1.7f}, 1.0f);
  // Ladder at +x.
  b.material(kTexWeatheredWood, Color::Ones(), 1.0f);
  for (float sy : {-0.25f, 0.25f}) b.cylinder({2.0f, sy, -0.2f}, {1.0f, sy, h + 0.1f}, 0.035f, 0.035f, 4, 1.0f, wood, wood);
  for (int k = 1; k < 12; ++k) {
    const float t = static_cast<float>(k) / 12.0f;
    const Vector3f p(2.0f - t * 1.0f, 0.0f, -0.2f + t * (h + 0.3f));
    b.cylinder(p + Vector3f(0, -0.25f, 0), p + Vector3f(0, 0.25f, 0), 0.02f, 0.02f, 4, 1.0f, wood, wood);
  }
}

void marker(Mesh& mesh) {
  Builder b(mesh);
  // Negative layer: emissive; the shader samples layer |layer|, the plain white one.
  b.material(-kTexPlain, Color(1.0f, 0.0f, 1.0f), 0.0f);
  b.blob({0, 0, 0}, {1, 1, 1}, 3, 0.0f, 0);
}

}  // namespace

void Mesh::compute_bounds() {
  float lo = 1e30f, hi = -1e30f;
  for (const Vertex& v : vertices) {
    lo = std::min(lo, v.pos[2]);
    hi = std::max(hi, v.pos[2]);
  }
  centre_z = 0.5f * (lo + hi);
  radius = 0;
  for (const Vertex& v : vertices) {
    radius = std::max(radius, Vector3f(v.pos[0], v.pos[1], v.pos[2] - centre_z).norm());
  }
}

int MeshLibrary::mesh_index(ObjectKind kind, int variant, int lod) {
  int index = 0;
  for (int k = 0; k < static_cast<int>(kind); ++k) index += kVariants[static_cast<std::size_t>(k)] * kLods;
  return index + variant * kLods + lod;
}

int MeshLibrary::mesh_count() { return mesh_index(ObjectKind::kCount, 0, 0); }

MeshLibrary build_meshes(std::uint64_t seed) {
  MeshLibrary lib;
  lib.meshes.resize(static_cast<std::size_t>(MeshLibrary::mesh_count()));
  // Meshes depend on the seed too: different seeds give differently shaped trees.
  for (int k = 0; k < kObjectKinds; ++k) {
    const auto kind = static_cast<ObjectKind>(k);
    for (int variant = 0; variant < kVariants[static_cast<std::size_t>(k)]; ++variant) {
      for (int lod = 0; lod < kLods; ++lod) {
        Mesh& mesh = lib.meshes[static_cast<std::size_t>(MeshLibrary::mesh_index(kind, variant, lod))];
        // The same stream for both levels of detail, so LOD 1 is a coarser copy of the same tree.
        Rng rng(seed, kStreamMeshes + static_cast<std::uint64_t>(k * 16 + variant));
        switch (kind) {
          case ObjectKind::kSpruce: spruce(mesh, variant, lod, rng); break;
          case ObjectKind::kPine: pine(mesh, variant, lod, rng); break;
          case ObjectKind::kBirch: birch(mesh, variant, lod, rng); break;
          case ObjectKind::kBush: bush(mesh, variant, rng); break;
          case ObjectKind::kFern: fern(mesh, variant, rng); break;
          case ObjectKind::kGrass: grass(mesh, variant, rng); break;
          case ObjectKind::kRock: rock(mesh, rng); break;
          case ObjectKind::kStump: stump(mesh, variant, rng); break;
          case ObjectKind::kLogPile: log_pile(mesh, variant, rng); break;
          case ObjectKind::kCabin: cabin(mesh); break;
          case ObjectKind::kSignPost: sign_post(mesh, variant); break;
          case ObjectKind::kTower: tower(mesh); break;
          case ObjectKind::kMarker: marker(mesh); break;
          case ObjectKind::kCount: break;
        }
        mesh.compute_bounds();
      }
    }
  }
  return lib;
}

// ------------------------------------------------------------------------------------ static geometry

StaticGeometry build_static_geometry(const World& world) {
  StaticGeometry out;
  Mesh& mesh = out.mesh;
  Builder b(mesh);
  const Heightfield& hf = world.terrain;
  Rng rng(world.seed, kStreamTerrain + 100);
  const std::uint32_t s_tone = rng.next_u32(), s_heather = rng.next_u32(), s_moss = rng.next_u32();

  // Ground darkening under the canopy: tree counts on a 4 m grid, blurred.
  const double ao_cell = 4.0;
  const int anx = static_cast<int>(hf.extent().x() / ao_cell) + 1, any = static_cast<int>(hf.extent().y() / ao_cell) + 1;
  std::vector<float> trees(static_cast<std::size_t>(anx) * any, 0.0f);
  for (const ObjectInstance& inst : world.objects) {
    if (!is_tree(inst.kind) || inst.scale_z < 5.0f) continue;
    const int i = std::clamp(static_cast<int>((inst.position.x() - hf.origin().x()) / ao_cell), 0, anx - 1);
    const int j = std::clamp(static_cast<int>((inst.position.y() - hf.origin().y()) / ao_cell), 0, any - 1);
    trees[static_cast<std::size_t>(j) * anx + i] += 1.0f;
  }
  auto canopy = [&](double x, double y) {
    const double gx = (x - hf.origin().x()) / ao_cell - 0.5, gy = (y - hf.origin().y()) / ao_cell - 0.5;
    float sum = 0;
    for (int dj = -1; dj <= 2; ++dj) {
      for (int di = -1; di <= 2; ++di) {
        const int i = std::clamp(static_cast<int>(std::floor(gx)) + di, 0, anx - 1);
        const int j = std::clamp(static_cast<int>(std::floor(gy)) + dj, 0, any - 1);
        sum += trees[static_cast<std::size_t>(j) * anx + i];
      }
    }
    return sum;  // trees in about 16 x 16 m
  };

  constexpr int kTileCells = 16;
  const double margin = world.params.terrain.margin_m;
  b.material(kTexGround, Color::Ones(), 1.0f);
  for (int tj = 0; tj < hf.ny() - 1; tj += kTileCells) {
    for (int ti = 0; ti < hf.nx() - 1; ti += kTileCells) {
      const int ni = std::min(kTileCells, hf.nx() - 1 - ti), nj = std::min(kTileCells, hf.ny() - 1 - tj);
      const Eigen::Vector2d centre = hf.vertex_xy(ti, tj) + 0.5 * hf.cell() * Eigen::Vector2d(ni, nj);
      if (world.distance_to_road(centre.x(), centre.y()) > margin + 24.0) continue;
      StaticChunk chunk;
      chunk.first_index = static_cast<std::uint32_t>(mesh.indices.size());
      const auto first = static_cast<std::uint32_t>(mesh.vertices.size());
      float lo = 1e30f, hi = -1e30f;
      for (int j = 0; j <= nj; ++j) {
        for (int i = 0; i <= ni; ++i) {
          const Eigen::Vector2d p = hf.vertex_xy(ti + i, tj + j);
          const float z = hf.vertex(ti + i, tj + j);
          lo = std::min(lo, z);
          hi = std::max(hi, z);
          const auto fx = static_cast<float>(p.x()), fy = static_cast<float>(p.y());
          const float tone = 0.9f + 0.22f * fbm(fx / 30.0f, fy / 30.0f, s_tone, 3);
          const float heather = std::clamp(fbm(fx / 45.0f, fy / 45.0f, s_heather, 3) * 2.5f, 0.0f, 1.0f);
          const float moss = std::clamp(fbm(fx / 25.0f, fy / 25.0f, s_moss, 3) * 2.5f, 0.0f, 1.0f);
          Color c = Color::Constant(tone);
          c = c.cwiseProduct(Color(1.0f - 0.05f * heather, 1.0f - 0.2f * heather, 1.0f - 0.25f * heather));
          c = c.cwiseProduct(Color(1.0f - 0.12f * moss, 1.0f + 0.12f * moss, 1.0f - 0.15f * moss));
          const NearestRoad road = world.roads.nearest(p, 12.0);
          if (road.road >= 0) {  // the verge is grassier and lighter
            const float verge = static_cast<float>(1.0 - std::clamp((road.distance - 3.0) / 8.0, 0.0, 1.0));
            c = c.cwiseProduct(Color(1.0f + 0.05f * verge, 1.0f + 0.18f * verge, 1.0f - 0.05f * verge));
          }
          c *= std::clamp(1.08f - 0.022f * canopy(p.x(), p.y()), 0.6f, 1.0f);
          b.color(c);
          const Eigen::Vector3d n = hf.normal_at(p.x(), p.y());
          b.vertex({fx, fy, z}, n.cast<float>(), {fx / 4.0f, fy / 4.0f});
        }
      }
      const auto row = static_cast<std::uint32_t>(ni + 1);
      for (int j = 0; j < nj; ++j) {
        for (int i = 0; i < ni; ++i) {
          const std::uint32_t v00 = first + static_cast<std::uint32_t>(j) * row + static_cast<std::uint32_t>(i);
          const std::uint32_t v10 = v00 + 1, v01 = v00 + row, v11 = v01 + 1;
          // Split from (i, j) to (i+1, j+1), as Heightfield::height_at assumes.
          b.tri(v00, v10, v11);
          b.tri(v00, v11, v01);
        }
      }
      chunk.index_count = static_cast<std::uint32_t>(mesh.indices.size()) - chunk.first_index;
      const float half = 0.5f * static_cast<float>(hf.cell()) * static_cast<float>(std::max(ni, nj));
      chunk.centre = Vector3f(static_cast<float>(centre.x()), static_cast<float>(centre.y()), 0.5f * (lo + hi));
      chunk.radius = std::sqrt(2.0f * half * half + 0.25f * (hi - lo) * (hi - lo));
      out.chunks.push_back(chunk);
    }
  }

  // Road ribbons: crowned gravel between two verges, cut into ~20 m chunks.
  for (const Road& road : world.roads.roads()) {
    const float hw = static_cast<float>(road.width_m * 0.5);
    const float total = hw + static_cast<float>(kShoulder);
    const float offsets[9] = {-total, -hw, -0.7f * hw, -0.35f * hw, 0.0f, 0.35f * hw, 0.7f * hw, hw, total};
    const std::size_t n = road.points.size();
    const std::size_t per_chunk = 80;
    for (std::size_t start = 0; start + 1 < n; start += per_chunk) {
      const std::size_t end = std::min(n - 1, start + per_chunk);
      StaticChunk chunk;
      chunk.road = true;
      chunk.first_index = static_cast<std::uint32_t>(mesh.indices.size());
      const auto first = static_cast<std::uint32_t>(mesh.vertices.size());
      Eigen::AlignedBox3f box;
      for (std::size_t k = start; k <= end; ++k) {
        const RoadPoint& rp = road.points[k];
        const Eigen::Vector2f d(std::cos(static_cast<float>(rp.heading)), std::sin(static_cast<float>(rp.heading)));
        const Eigen::Vector2f left(-d.y(), d.x());
        const float tone = 0.92f + 0.16f * fbm(static_cast<float>(rp.s) / 20.0f, 3.7f, s_tone + 7, 2);
        for (int c = 0; c < 9; ++c) {
          const float o = offsets[c];
          const Eigen::Vector2f p = rp.p.cast<float>() + left * o;
          float z = static_cast<float>(rp.z + road.render_lift_m);
          if (std::abs(o) <= hw) {
            z += 0.06f * (1.0f - (o / hw) * (o / hw));  // crowned: water runs off to the sides
          } else {
            z = std::max(z - 0.1f, static_cast<float>(hf.height_at(p.x(), p.y())) + 0.03f);
          }
          // Never let the terrain poke through between the ribbon's vertices.
          z = std::max(z, static_cast<float>(hf.height_at(p.x(), p.y())) + 0.02f);
          b.material(kTexRoad, Color::Constant(tone), 1.0f);
          b.vertex({p.x(), p.y(), z}, Vector3f(0, 0, 1), {(o + total) / (2.0f * total), static_cast<float>(rp.s / 8.0)});
          box.extend(Vector3f(p.x(), p.y(), z));
        }
      }
      for (std::size_t k = 0; k < end - start; ++k) {
        for (std::uint32_t c = 0; c < 8; ++c) {
          const std::uint32_t a = first + static_cast<std::uint32_t>(k) * 9 + c;
          // Offsets grow to the left of the direction of travel: this order faces up.
          b.quad(a, a + 9, a + 10, a + 1);
        }
      }
      chunk.index_count = static_cast<std::uint32_t>(mesh.indices.size()) - chunk.first_index;
      chunk.centre = box.center();
      chunk.radius = 0.5f * box.sizes().norm();
      out.chunks.push_back(chunk);
    }
  }
  return out;
}

}  // namespace retrace::tools::synth
