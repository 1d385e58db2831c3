#include "tools/synth/renderer.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GLES3/gl3.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numbers>

#include <fmt/format.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "tools/synth/shaders.h"

namespace retrace::tools::synth {

using platform::make_error;
using platform::Pose;
using platform::Result;
using platform::Status;

Eigen::Matrix4d projection_from_intrinsics(const PinholeCamera& c, double n, double f) {
  Eigen::Matrix4d p = Eigen::Matrix4d::Zero();
  p(0, 0) = 2.0 * c.fx / c.width;
  p(0, 2) = 1.0 - 2.0 * (c.cx + 0.5) / c.width;
  p(1, 1) = 2.0 * c.fy / c.height;
  p(1, 2) = 2.0 * (c.cy + 0.5) / c.height - 1.0;
  p(2, 2) = -(f + n) / (f - n);
  p(2, 3) = -2.0 * f * n / (f - n);
  p(3, 2) = -1.0;
  return p;
}

Eigen::Matrix4d view_from_pose(const Pose& T_world_cam) {
  const Eigen::Matrix4d flip = Eigen::Vector4d(1, -1, -1, 1).asDiagonal();
  return flip * T_world_cam.inverse().matrix();
}

cv::Mat rgba_bottom_up_to_bgr(const std::uint8_t* rgba, int width, int height) {
  // NOLINTNEXTLINE(cppcoreguidelines-pro-type-const-cast): cv::Mat wraps without copying; only read.
  const cv::Mat src(height, width, CV_8UC4, const_cast<std::uint8_t*>(rgba));
  cv::Mat flipped, bgr;
  cv::flip(src, flipped, 0);
  cv::cvtColor(flipped, bgr, cv::COLOR_RGBA2BGR);
  return bgr;
}

namespace {

// Mipmaps the bound texture and sets trilinear-ish filtering with wrap-around, as every tiled
// material and the cloud layer want.
void mipmapped_repeating(GLenum target) {
  glGenerateMipmap(target);
  glTexParameteri(target, GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_NEAREST);
  glTexParameteri(target, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTexParameteri(target, GL_TEXTURE_WRAP_S, GL_REPEAT);
  glTexParameteri(target, GL_TEXTURE_WRAP_T, GL_REPEAT);
}

constexpr double kNear = 0.3;
constexpr float kCellSize = 32.0f;

struct GpuInstance {
  float pos_yaw[4];
  float scale[4];  // xy, z, cos(yaw), sin(yaw): the trigonometry once per instance, not per vertex
  std::uint8_t tint[4];
  std::uint8_t light[4];  // sun light at the foot, sampled on the CPU (no texture fetch per vertex)
};
static_assert(sizeof(GpuInstance) == 40);

struct MeshRange {
  std::uint32_t first_index = 0;
  std::uint32_t count = 0;
  bool double_sided = false;
  float centre_z = 0, radius = 0;
};

struct Program {
  GLuint id = 0;
  GLint view_proj = -1, eye = -1, sun_dir = -1, sun_color = -1, sky_ambient = -1, ground_ambient = -1,
        fog_density = -1, far_plane = -1, shadow_map = -1, fog_color = -1, exposure = -1;
  GLint eye_to_world = -1, projection = -1, zenith = -1, cloud_cover = -1, cloud_offset = -1;
  GLint ground_detail = -1;
  GLint look = -1;
};

Result<GLuint> compile(GLenum type, const std::string& source) {
  const GLuint shader = glCreateShader(type);
  const char* text = source.c_str();
  glShaderSource(shader, 1, &text, nullptr);
  glCompileShader(shader);
  GLint ok = 0;
  glGetShaderiv(shader, GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[4096];
    glGetShaderInfoLog(shader, sizeof log, nullptr, log);
    glDeleteShader(shader);
    return make_error("synth renderer: shader does not compile: {}", log);
  }
  return shader;
}

Result<Program> link(const char* vertex, const char* fragment, const std::string& defines) {
  const std::string header = "#version 300 es\n" + defines;
  auto vs = compile(GL_VERTEX_SHADER, header + vertex);
  if (!vs.ok()) return vs.error();
  auto fs = compile(GL_FRAGMENT_SHADER, header + fragment);
  if (!fs.ok()) return fs.error();
  Program p;
  p.id = glCreateProgram();
  glAttachShader(p.id, *vs);
  glAttachShader(p.id, *fs);
  glLinkProgram(p.id);
  glDeleteShader(*vs);
  glDeleteShader(*fs);
  GLint ok = 0;
  glGetProgramiv(p.id, GL_LINK_STATUS, &ok);
  if (!ok) {
    char log[4096];
    glGetProgramInfoLog(p.id, sizeof log, nullptr, log);
    return make_error("synth renderer: program does not link: {}", log);
  }
  auto loc = [&](const char* name) { return glGetUniformLocation(p.id, name); };
  p.view_proj = loc("u_view_proj");
  p.eye = loc("u_eye");
  p.sun_dir = loc("u_sun_dir");
  p.sun_color = loc("u_sun_color");
  p.sky_ambient = loc("u_sky_ambient");
  p.ground_ambient = loc("u_ground_ambient");
  p.fog_density = loc("u_fog_density");
  p.far_plane = loc("u_far");
  p.shadow_map = loc("u_shadow_map");
  p.fog_color = loc("u_fog_color");
  p.exposure = loc("u_exposure");
  p.eye_to_world = loc("u_eye_to_world");
  p.projection = loc("u_projection");
  p.zenith = loc("u_zenith");
  p.cloud_cover = loc("u_cloud_cover");
  p.cloud_offset = loc("u_cloud_offset");
  p.ground_detail = loc("u_ground_detail");
  p.look = loc("u_look");
  glUseProgram(p.id);
  glUniform1i(loc("u_textures"), 0);
  glUniform1i(loc("u_shadow"), 1);
  glUniform1i(loc("u_clouds"), 2);
  return p;
}

void vertex_layout() {
  const auto stride = static_cast<GLsizei>(sizeof(Vertex));
  glEnableVertexAttribArray(0);
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(offsetof(Vertex, pos)));
  glEnableVertexAttribArray(1);
  glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(offsetof(Vertex, normal)));
  glEnableVertexAttribArray(2);
  glVertexAttribPointer(2, 2, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(offsetof(Vertex, uv)));
  glEnableVertexAttribArray(3);
  glVertexAttribPointer(3, 4, GL_UNSIGNED_BYTE, GL_TRUE, stride, reinterpret_cast<void*>(offsetof(Vertex, color)));
  glEnableVertexAttribArray(4);
  glVertexAttribPointer(4, 2, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(offsetof(Vertex, layer)));
}

struct Sky {
  Eigen::Vector3f zenith, horizon, sun_color, sky_ambient, ground_ambient;
};

// Colours of the sky and the light, from the sun's height: warmer and dimmer near the horizon.
Sky sky_for(const Environment& env) {
  const float el = static_cast<float>(std::clamp(env.sun_elevation_deg, 0.0, 90.0)) / 90.0f;
  const float low = std::clamp(1.0f - el * 2.2f, 0.0f, 1.0f);  // 1 at the horizon, 0 above ~40 degrees
  const float cover = static_cast<float>(env.cloud_cover);
  Sky s;
  s.zenith = Eigen::Vector3f(0.20f, 0.38f, 0.72f) * (1.0f - 0.25f * low);
  s.horizon = Eigen::Vector3f(0.68f, 0.76f, 0.84f) * (1.0f - low) + Eigen::Vector3f(0.80f, 0.72f, 0.62f) * low;
  s.horizon = s.horizon * (1.0f - 0.3f * cover) + Eigen::Vector3f(0.72f, 0.74f, 0.76f) * (0.3f * cover);
  s.sun_color = (Eigen::Vector3f(1.0f, 0.93f, 0.82f) * (1.0f - low) + Eigen::Vector3f(1.0f, 0.72f, 0.48f) * low) *
                (1.05f - 0.35f * low) * (1.0f - 0.25f * cover);
  s.sky_ambient = Eigen::Vector3f(0.30f, 0.36f, 0.46f) * (1.0f + 0.25f * cover);
  s.ground_ambient = Eigen::Vector3f(0.16f, 0.16f, 0.11f);
  return s;
}

float view_distance(ObjectKind kind, float far_m) {
  switch (kind) {
    case ObjectKind::kGrass: return std::min(far_m, 30.0f);
    case ObjectKind::kFern: return std::min(far_m, 35.0f);
    case ObjectKind::kBush: return std::min(far_m, 45.0f);
    case ObjectKind::kRock:
    case ObjectKind::kStump: return std::min(far_m, 70.0f);
    case ObjectKind::kLogPile: return std::min(far_m, 100.0f);
    default: return far_m;
  }
}

}  // namespace

struct GlRenderer::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  int width = 0, height = 0;
  GLuint fbo[2] = {0, 0}, color_rb[2] = {0, 0}, depth_rb[2] = {0, 0};
  int drawn_width[2] = {0, 0}, drawn_height[2] = {0, 0};  // the last view drawn into each, <= width x height
  Program scene, ground, sky;
  GLuint textures = 0, shadow_tex = 0, cloud_tex = 0;
  GLuint mesh_vbo = 0, mesh_ibo = 0, mesh_vao = 0, instance_vbo = 0;
  GLuint static_vbo = 0, static_ibo = 0, static_vao = 0, empty_vao = 0;
  std::vector<MeshRange> meshes;
  std::vector<StaticChunk> chunks;
  const World* world = nullptr;
  float far_m = 160.0f;

  // Instances bucketed on a grid, for culling.
  struct Cell {
    Eigen::Vector3f centre;
    float radius;
    std::vector<std::uint32_t> objects;
  };
  std::vector<Cell> cells;

  Environment env;
  Sky sky_colors;
  Eigen::Vector3d shadow_sun = Eigen::Vector3d::Zero();
  int shadow_pass = -1;
  Eigen::Vector4f shadow_xform = Eigen::Vector4f::Zero();
  ShadowMap shadow;  // the CPU copy, for per-instance light

  std::uint8_t light_at(const Eigen::Vector3f& p) const {
    if (shadow.light.empty()) return 255;
    const int x = std::clamp(static_cast<int>((p.x() - shadow.origin.x()) / shadow.texel), 0, shadow.width - 1);
    const int y = std::clamp(static_cast<int>((p.y() - shadow.origin.y()) / shadow.texel), 0, shadow.height - 1);
    return shadow.light[static_cast<std::size_t>(y) * shadow.width + x];
  }

  // The current rig pose's draw lists.
  struct Draw {
    int mesh;
    int first_instance;
    int count;
  };
  std::vector<Draw> draws;
  std::vector<int> road_chunks, terrain_chunks;
  std::vector<GpuInstance> staging;
  struct Candidate {
    float distance2;
    std::uint32_t object;
  };
  std::vector<std::vector<Candidate>> per_mesh;

  ~Impl() {
    if (context != EGL_NO_CONTEXT) {
      eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, context);
      const GLuint buffers[] = {mesh_vbo, mesh_ibo, instance_vbo, static_vbo, static_ibo};
      glDeleteBuffers(5, buffers);
      const GLuint arrays[] = {mesh_vao, static_vao, empty_vao};
      glDeleteVertexArrays(3, arrays);
      const GLuint texs[] = {textures, shadow_tex, cloud_tex};
      glDeleteTextures(3, texs);
      glDeleteRenderbuffers(2, color_rb);
      glDeleteRenderbuffers(2, depth_rb);
      glDeleteFramebuffers(2, fbo);
      for (GLuint p : {scene.id, ground.id, sky.id}) glDeleteProgram(p);
      eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      eglDestroyContext(display, context);
      // No eglTerminate: the display is shared by every renderer in the process.
    }
  }

  void set_common_uniforms(const Program& p, const Eigen::Matrix4f& vp, const Eigen::Vector3f& eye) const {
    glUseProgram(p.id);
    glUniformMatrix4fv(p.view_proj, 1, GL_FALSE, vp.data());
    glUniform3fv(p.eye, 1, eye.data());
    const Eigen::Vector3f sun = env.sun_direction().cast<float>();
    glUniform3fv(p.sun_dir, 1, sun.data());
    glUniform3fv(p.sun_color, 1, sky_colors.sun_color.data());
    glUniform3fv(p.sky_ambient, 1, sky_colors.sky_ambient.data());
    glUniform3fv(p.ground_ambient, 1, sky_colors.ground_ambient.data());
    glUniform1f(p.fog_density, static_cast<float>(env.fog_density));
    glUniform1f(p.far_plane, far_m);
    glUniform4fv(p.shadow_map, 1, shadow_xform.data());
    glUniform3fv(p.fog_color, 1, sky_colors.horizon.data());
    glUniform1f(p.exposure, static_cast<float>(env.exposure));
    if (p.look >= 0) {
      glUniform3f(p.look, static_cast<float>(env.wetness), static_cast<float>(env.snow),
                  static_cast<float>(env.autumn));
    }
    if (p.ground_detail >= 0 && world != nullptr) {
      glUniform1f(p.ground_detail, static_cast<float>(world->params.terrain.ground_detail));
    }
  }
};

GlRenderer::GlRenderer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
GlRenderer::~GlRenderer() = default;

Result<std::unique_ptr<GlRenderer>> GlRenderer::create(int width, int height) {
  auto impl = std::make_unique<Impl>();
  impl->width = width;
  impl->height = height;
  auto get_platform_display =
      reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (get_platform_display != nullptr) {
    impl->display = get_platform_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
  }
  if (impl->display == EGL_NO_DISPLAY) impl->display = eglGetDisplay(EGL_DEFAULT_DISPLAY);
  if (impl->display == EGL_NO_DISPLAY) return make_error("synth renderer: no EGL display (surfaceless platform)");
  EGLint major = 0, minor = 0;
  if (!eglInitialize(impl->display, &major, &minor)) {
    return make_error("synth renderer: eglInitialize failed (EGL error 0x{:x})", eglGetError());
  }
  if (!eglBindAPI(EGL_OPENGL_ES_API)) return make_error("synth renderer: EGL has no OpenGL ES");
  const EGLint config_attribs[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_ES3_BIT, EGL_NONE};
  EGLConfig config = nullptr;
  EGLint configs = 0;
  eglChooseConfig(impl->display, config_attribs, &config, 1, &configs);
  const EGLint context_attribs[] = {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 0, EGL_NONE};
  impl->context = eglCreateContext(impl->display, configs > 0 ? config : EGL_NO_CONFIG_KHR, EGL_NO_CONTEXT, context_attribs);
  if (impl->context == EGL_NO_CONTEXT) {
    return make_error("synth renderer: cannot create an OpenGL ES 3 context (EGL error 0x{:x})", eglGetError());
  }
  if (!eglMakeCurrent(impl->display, EGL_NO_SURFACE, EGL_NO_SURFACE, impl->context)) {
    return make_error("synth renderer: cannot make the context current without a surface (EGL error 0x{:x})",
                      eglGetError());
  }
  for (int i = 0; i < 2; ++i) {
    glGenFramebuffers(1, &impl->fbo[i]);
    glBindFramebuffer(GL_FRAMEBUFFER, impl->fbo[i]);
    glGenRenderbuffers(1, &impl->color_rb[i]);
    glBindRenderbuffer(GL_RENDERBUFFER, impl->color_rb[i]);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, width, height);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, impl->color_rb[i]);
    glGenRenderbuffers(1, &impl->depth_rb[i]);
    glBindRenderbuffer(GL_RENDERBUFFER, impl->depth_rb[i]);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT24, width, height);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, impl->depth_rb[i]);
    if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE) {
      return make_error("synth renderer: the {}x{} framebuffer is incomplete", width, height);
    }
  }
  auto scene = link(shaders::kSceneVertex, shaders::kSceneFragment, "");
  if (!scene.ok()) return scene.error();
  auto ground = link(shaders::kSceneVertex, shaders::kSceneFragment, "#define GROUND 1\n");
  if (!ground.ok()) return ground.error();
  auto sky = link(shaders::kSkyVertex, shaders::kSkyFragment, "");
  if (!sky.ok()) return sky.error();
  impl->scene = *scene;
  impl->ground = *ground;
  impl->sky = *sky;
  return std::unique_ptr<GlRenderer>(new GlRenderer(std::move(impl)));
}

std::string GlRenderer::description() const {
  return fmt::format("{} | {}", reinterpret_cast<const char*>(glGetString(GL_RENDERER)),
                     reinterpret_cast<const char*>(glGetString(GL_VERSION)));
}

Status GlRenderer::load(const World& world, const MeshLibrary& library, const TextureSet& textures) {
  Impl& m = *impl_;
  m.world = &world;
  m.far_m = static_cast<float>(world.params.environment.view_distance_m);

  // Textures: the material array (mipmapped), clouds; the shadow map comes with the environment.
  glGenTextures(1, &m.textures);
  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_2D_ARRAY, m.textures);
  glTexImage3D(GL_TEXTURE_2D_ARRAY, 0, GL_RGBA8, textures.size, textures.size, kTexLayers, 0, GL_RGBA, GL_UNSIGNED_BYTE,
               textures.layers.data());
  mipmapped_repeating(GL_TEXTURE_2D_ARRAY);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glGenTextures(1, &m.cloud_tex);
  glActiveTexture(GL_TEXTURE2);
  glBindTexture(GL_TEXTURE_2D, m.cloud_tex);
  glTexImage2D(GL_TEXTURE_2D, 0, GL_R8, kCloudTextureSize, kCloudTextureSize, 0, GL_RED, GL_UNSIGNED_BYTE,
               textures.clouds.data());
  mipmapped_repeating(GL_TEXTURE_2D);
  glGenTextures(1, &m.shadow_tex);
  glActiveTexture(GL_TEXTURE1);
  glBindTexture(GL_TEXTURE_2D, m.shadow_tex);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
  const std::uint8_t white = 255;
  glTexImage2D(GL_TEXTURE_2D, 0, GL_R8, 1, 1, 0, GL_RED, GL_UNSIGNED_BYTE, &white);

  // Object meshes in one buffer pair; indices are rebased so no base-vertex draws are needed.
  std::vector<Vertex> vertices;
  std::vector<std::uint32_t> indices;
  m.meshes.clear();
  for (const Mesh& mesh : library.meshes) {
    MeshRange range;
    range.first_index = static_cast<std::uint32_t>(indices.size());
    range.count = static_cast<std::uint32_t>(mesh.indices.size());
    range.double_sided = mesh.double_sided;
    range.centre_z = mesh.centre_z;
    range.radius = mesh.radius;
    const auto base = static_cast<std::uint32_t>(vertices.size());
    vertices.insert(vertices.end(), mesh.vertices.begin(), mesh.vertices.end());
    for (std::uint32_t i : mesh.indices) indices.push_back(base + i);
    m.meshes.push_back(range);
  }
  glGenVertexArrays(1, &m.mesh_vao);
  glBindVertexArray(m.mesh_vao);
  glGenBuffers(1, &m.mesh_vbo);
  glBindBuffer(GL_ARRAY_BUFFER, m.mesh_vbo);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(vertices.size() * sizeof(Vertex)), vertices.data(), GL_STATIC_DRAW);
  vertex_layout();
  glGenBuffers(1, &m.mesh_ibo);
  glBindBuffer(GL_ELEMENT_ARRAY_BUFFER, m.mesh_ibo);
  glBufferData(GL_ELEMENT_ARRAY_BUFFER, static_cast<GLsizeiptr>(indices.size() * sizeof(std::uint32_t)), indices.data(),
               GL_STATIC_DRAW);
  glGenBuffers(1, &m.instance_vbo);
  glBindBuffer(GL_ARRAY_BUFFER, m.instance_vbo);
  for (GLuint a = 5; a <= 8; ++a) {
    glEnableVertexAttribArray(a);
    glVertexAttribDivisor(a, 1);
  }

  // Terrain and roads.
  const StaticGeometry geometry = build_static_geometry(world);
  m.chunks = geometry.chunks;
  glGenVertexArrays(1, &m.static_vao);
  glBindVertexArray(m.static_vao);
  glGenBuffers(1, &m.static_vbo);
  glBindBuffer(GL_ARRAY_BUFFER, m.static_vbo);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(geometry.mesh.vertices.size() * sizeof(Vertex)),
               geometry.mesh.vertices.data(), GL_STATIC_DRAW);
  vertex_layout();
  glGenBuffers(1, &m.static_ibo);
  glBindBuffer(GL_ELEMENT_ARRAY_BUFFER, m.static_ibo);
  glBufferData(GL_ELEMENT_ARRAY_BUFFER, static_cast<GLsizeiptr>(geometry.mesh.indices.size() * sizeof(std::uint32_t)),
               geometry.mesh.indices.data(), GL_STATIC_DRAW);
  glGenVertexArrays(1, &m.empty_vao);
  glBindVertexArray(0);

  // The culling grid.
  const Eigen::Vector2d origin = world.terrain.origin();
  const int nx = static_cast<int>(world.terrain.extent().x() / kCellSize) + 1;
  const int ny = static_cast<int>(world.terrain.extent().y() / kCellSize) + 1;
  std::vector<Eigen::AlignedBox3f> boxes(static_cast<std::size_t>(nx) * ny);
  std::vector<std::vector<std::uint32_t>> members(boxes.size());
  for (std::uint32_t i = 0; i < world.objects.size(); ++i) {
    const ObjectInstance& inst = world.objects[i];
    const int cx = std::clamp(static_cast<int>((inst.position.x() - origin.x()) / kCellSize), 0, nx - 1);
    const int cy = std::clamp(static_cast<int>((inst.position.y() - origin.y()) / kCellSize), 0, ny - 1);
    const std::size_t c = static_cast<std::size_t>(cy) * nx + cx;
    const MeshRange& mesh = m.meshes[static_cast<std::size_t>(MeshLibrary::mesh_index(inst.kind, inst.variant, 0))];
    const float r = mesh.radius * std::max(inst.scale_xy, inst.scale_z);
    const Eigen::Vector3f centre = inst.position + Eigen::Vector3f(0, 0, mesh.centre_z * inst.scale_z);
    boxes[c].extend(centre - Eigen::Vector3f::Constant(r));
    boxes[c].extend(centre + Eigen::Vector3f::Constant(r));
    members[c].push_back(i);
  }
  m.cells.clear();
  for (std::size_t c = 0; c < boxes.size(); ++c) {
    if (members[c].empty()) continue;
    m.cells.push_back({boxes[c].center(), 0.5f * boxes[c].sizes().norm(), std::move(members[c])});
  }
  m.per_mesh.assign(m.meshes.size(), {});
  const GLenum error = glGetError();
  if (error != GL_NO_ERROR) return make_error("synth renderer: GL error 0x{:x} while uploading the world", error);
  return {};
}

void GlRenderer::set_environment(const Environment& environment) {
  Impl& m = *impl_;
  m.env = environment;
  m.sky_colors = sky_for(environment);
  const Eigen::Vector3d sun = environment.sun_direction();
  if (((sun - m.shadow_sun).norm() > 1e-9 || environment.pass != m.shadow_pass) && m.world != nullptr) {
    m.shadow = compute_shadow_map(*m.world, sun, environment.pass);
    m.shadow_pass = environment.pass;
    const ShadowMap& map = m.shadow;
    glActiveTexture(GL_TEXTURE1);
    glBindTexture(GL_TEXTURE_2D, m.shadow_tex);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_R8, map.width, map.height, 0, GL_RED, GL_UNSIGNED_BYTE, map.light.data());
    m.shadow_xform = Eigen::Vector4f(static_cast<float>(map.origin.x()), static_cast<float>(map.origin.y()),
                                     static_cast<float>(1.0 / (map.width * map.texel)),
                                     static_cast<float>(1.0 / (map.height * map.texel)));
    m.shadow_sun = sun;
  }
}

void GlRenderer::prepare(const Pose& T_world_cam, const PinholeCamera& camera, double baseline_m) {
  Impl& m = *impl_;
  const Eigen::Matrix3f R_cam_world = T_world_cam.rotation().transpose().cast<float>();
  const Eigen::Vector3f eye = T_world_cam.t.cast<float>();
  // Inward normals of the four side planes of the view frustum, in the camera frame.
  const float left = static_cast<float>((camera.cx + 0.5) / camera.fx);
  const float right = static_cast<float>((camera.width - 0.5 - camera.cx) / camera.fx);
  const float top = static_cast<float>((camera.cy + 0.5) / camera.fy);
  const float bottom = static_cast<float>((camera.height - 0.5 - camera.cy) / camera.fy);
  const Eigen::Vector3f planes[4] = {Eigen::Vector3f(1, 0, left).normalized(), Eigen::Vector3f(-1, 0, right).normalized(),
                                     Eigen::Vector3f(0, 1, top).normalized(), Eigen::Vector3f(0, -1, bottom).normalized()};
  const auto slack = static_cast<float>(baseline_m);
  auto visible = [&](const Eigen::Vector3f& centre, float radius) {
    const Eigen::Vector3f p = R_cam_world * (centre - eye);
    if (p.z() + radius < static_cast<float>(kNear)) return false;
    for (const Eigen::Vector3f& n : planes) {
      if (n.dot(p) < -(radius + slack)) return false;
    }
    return true;
  };
  for (auto& list : m.per_mesh) list.clear();
  const float far_m = m.far_m;
  for (const Impl::Cell& cell : m.cells) {
    if ((cell.centre - eye).norm() - cell.radius > far_m) continue;
    if (!visible(cell.centre, cell.radius)) continue;
    for (std::uint32_t index : cell.objects) {
      const ObjectInstance& inst = m.world->objects[index];
      if (!inst.present_on(m.env.pass)) continue;
      const int mesh0 = MeshLibrary::mesh_index(inst.kind, inst.variant, 0);
      const MeshRange& range = m.meshes[static_cast<std::size_t>(mesh0)];
      const float r = range.radius * std::max(inst.scale_xy, inst.scale_z);
      const Eigen::Vector3f centre = inst.position + Eigen::Vector3f(0, 0, range.centre_z * inst.scale_z);
      const float d2 = (centre - eye).squaredNorm();
      const float limit = view_distance(inst.kind, far_m) + r;
      if (d2 > limit * limit) continue;
      if (!visible(centre, r)) continue;
      const int lod = is_tree(inst.kind) && d2 > kLodDistance * kLodDistance ? 1 : 0;
      m.per_mesh[static_cast<std::size_t>(mesh0 + lod)].push_back({d2, index});
    }
  }
  // Near trees first, then the small things, then distant trees: early depth rejection saves the
  // most fragment work when the nearest occluders go first.
  std::vector<int> order;
  for (int pass = 0; pass < 3; ++pass) {
    for (int k = 0; k < kObjectKinds; ++k) {
      const auto kind = static_cast<ObjectKind>(k);
      for (int v = 0; v < kVariants[static_cast<std::size_t>(k)]; ++v) {
        for (int lod = 0; lod < kLods; ++lod) {
          const bool near_tree = is_tree(kind) && lod == 0, far_tree = is_tree(kind) && lod == 1;
          const bool other = !is_tree(kind) && lod == 0;
          if ((pass == 0 && near_tree) || (pass == 1 && other) || (pass == 2 && far_tree)) {
            order.push_back(MeshLibrary::mesh_index(kind, v, lod));
          }
        }
      }
    }
  }
  for (int mesh : order) {
    auto& list = m.per_mesh[static_cast<std::size_t>(mesh)];
    std::sort(list.begin(), list.end(), [](const Impl::Candidate& a, const Impl::Candidate& b) {
      return a.distance2 < b.distance2 || (a.distance2 == b.distance2 && a.object < b.object);
    });
  }
  // Draws go band by band in distance, so that across meshes too the near occluders come first.
  m.staging.clear();
  m.draws.clear();
  std::vector<std::size_t> next(m.per_mesh.size(), 0);
  for (float band : {6.0f, 12.0f, 24.0f, 48.0f, 1e30f}) {
    const float band2 = band * band;
    for (int mesh : order) {
      const auto& list = m.per_mesh[static_cast<std::size_t>(mesh)];
      std::size_t& i = next[static_cast<std::size_t>(mesh)];
      const int first = static_cast<int>(m.staging.size());
      for (; i < list.size() && list[i].distance2 < band2; ++i) {
        const ObjectInstance& inst = m.world->objects[list[i].object];
        GpuInstance g{};
        g.pos_yaw[0] = inst.position.x();
        g.pos_yaw[1] = inst.position.y();
        g.pos_yaw[2] = inst.position.z();
        g.pos_yaw[3] = inst.yaw;
        g.scale[0] = inst.scale_xy;
        g.scale[1] = inst.scale_z;
        g.scale[2] = std::cos(inst.yaw);
        g.scale[3] = std::sin(inst.yaw);
        std::memcpy(g.tint, inst.tint.data(), 4);
        g.light[0] = m.light_at(inst.position);
        m.staging.push_back(g);
      }
      const int count = static_cast<int>(m.staging.size()) - first;
      if (count > 0) m.draws.push_back({mesh, first, count});
    }
  }
  glBindBuffer(GL_ARRAY_BUFFER, m.instance_vbo);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(m.staging.size() * sizeof(GpuInstance)), m.staging.data(),
               GL_STREAM_DRAW);

  std::vector<std::pair<float, int>> terrain;
  m.road_chunks.clear();
  for (int i = 0; i < static_cast<int>(m.chunks.size()); ++i) {
    const StaticChunk& c = m.chunks[static_cast<std::size_t>(i)];
    const float d = (c.centre - eye).norm();
    if (d - c.radius > far_m || !visible(c.centre, c.radius)) continue;
    if (c.road) m.road_chunks.push_back(i);
    else terrain.emplace_back(d, i);
  }
  std::sort(terrain.begin(), terrain.end());
  m.terrain_chunks.clear();
  for (const auto& [d, i] : terrain) m.terrain_chunks.push_back(i);
  stats_.instances = static_cast<int>(m.staging.size());
  stats_.triangles = 0;
  for (const Impl::Draw& d : m.draws) stats_.triangles += static_cast<long>(d.count) * m.meshes[static_cast<std::size_t>(d.mesh)].count / 3;
  for (int i : m.road_chunks) stats_.triangles += m.chunks[static_cast<std::size_t>(i)].index_count / 3;
  for (int i : m.terrain_chunks) stats_.triangles += m.chunks[static_cast<std::size_t>(i)].index_count / 3;
  stats_.chunks = static_cast<int>(m.road_chunks.size() + m.terrain_chunks.size());
}

Status GlRenderer::render(const Pose& T_world_cam, const PinholeCamera& camera, std::vector<std::uint8_t>& rgba) {
  if (auto s = draw(T_world_cam, camera, 0); !s.ok()) return s;
  return read(0, rgba);
}

Status GlRenderer::render_pair(const Pose& T_world_left, const Pose& T_world_right, const PinholeCamera& camera,
                               std::vector<std::uint8_t>& left, std::vector<std::uint8_t>& right) {
  if (auto s = draw(T_world_left, camera, 0); !s.ok()) return s;
  // Binding the second framebuffer hands the first one's scene to the rasteriser threads.
  if (auto s = draw(T_world_right, camera, 1); !s.ok()) return s;
  if (auto s = read(0, left); !s.ok()) return s;
  return read(1, right);
}

Status GlRenderer::read(int framebuffer, std::vector<std::uint8_t>& rgba) {
  Impl& m = *impl_;
  glBindFramebuffer(GL_FRAMEBUFFER, m.fbo[framebuffer]);
  const int width = m.drawn_width[framebuffer], height = m.drawn_height[framebuffer];
  rgba.resize(static_cast<std::size_t>(width) * height * 4);
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadPixels(0, 0, width, height, GL_RGBA, GL_UNSIGNED_BYTE, rgba.data());
  const GLenum error = glGetError();
  if (error != GL_NO_ERROR) return make_error("synth renderer: GL error 0x{:x} while reading back", error);
  return {};
}

Status GlRenderer::draw(const Pose& T_world_cam, const PinholeCamera& camera, int framebuffer) {
  Impl& m = *impl_;
  if (camera.width > m.width || camera.height > m.height) {
    return make_error("synth renderer: camera is {}x{}, larger than the framebuffer's {}x{}", camera.width,
                      camera.height, m.width, m.height);
  }
  m.drawn_width[framebuffer] = camera.width;
  m.drawn_height[framebuffer] = camera.height;
  const Eigen::Matrix4d P = projection_from_intrinsics(camera, kNear, m.far_m);
  const Eigen::Matrix4d V = view_from_pose(T_world_cam);
  const Eigen::Matrix4f vp = (P * V).cast<float>();
  const Eigen::Vector3f eye = T_world_cam.t.cast<float>();
  int draw_calls = 0;

  glBindFramebuffer(GL_FRAMEBUFFER, m.fbo[framebuffer]);
  glViewport(0, 0, camera.width, camera.height);
  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  glDepthMask(GL_TRUE);
  glEnable(GL_CULL_FACE);
  glCullFace(GL_BACK);
  glFrontFace(GL_CCW);
  glClearColor(0, 0, 0, 1);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  glActiveTexture(GL_TEXTURE0);
  glBindTexture(GL_TEXTURE_2D_ARRAY, m.textures);
  glActiveTexture(GL_TEXTURE1);
  glBindTexture(GL_TEXTURE_2D, m.shadow_tex);
  glActiveTexture(GL_TEXTURE2);
  glBindTexture(GL_TEXTURE_2D, m.cloud_tex);

  // Static geometry draws with the instance attributes held constant: identity placement.
  auto identity_instance = [] {
    glVertexAttrib4f(5, 0, 0, 0, 0);
    glVertexAttrib4f(6, 1, 1, 1, 0);  // scale 1, cos 1, sin 0
    glVertexAttrib4f(7, 0.5f, 0.5f, 0.5f, 1.0f);
    glVertexAttrib4f(8, 1, 1, 1, 1);
  };

  // 1. The road, nearest and covering much of the lower image; pulled forward so the terrain
  //    under it never shows through.
  m.set_common_uniforms(m.ground, vp, eye);
  glBindVertexArray(m.static_vao);
  identity_instance();
  glEnable(GL_POLYGON_OFFSET_FILL);
  glPolygonOffset(-1.0f, -2.0f);
  for (int i : m.road_chunks) {
    const StaticChunk& c = m.chunks[static_cast<std::size_t>(i)];
    glDrawElements(GL_TRIANGLES, static_cast<GLsizei>(c.index_count), GL_UNSIGNED_INT,
                   reinterpret_cast<void*>(static_cast<std::uintptr_t>(c.first_index) * sizeof(std::uint32_t)));
    ++draw_calls;
  }
  glDisable(GL_POLYGON_OFFSET_FILL);

  // 2. Objects, instanced.
  m.set_common_uniforms(m.scene, vp, eye);
  glBindVertexArray(m.mesh_vao);
  glBindBuffer(GL_ARRAY_BUFFER, m.instance_vbo);
  for (const Impl::Draw& d : m.draws) {
    const MeshRange& range = m.meshes[static_cast<std::size_t>(d.mesh)];
    const auto base = static_cast<std::uintptr_t>(d.first_instance) * sizeof(GpuInstance);
    const auto stride = static_cast<GLsizei>(sizeof(GpuInstance));
    glVertexAttribPointer(5, 4, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(base + offsetof(GpuInstance, pos_yaw)));
    glVertexAttribPointer(6, 4, GL_FLOAT, GL_FALSE, stride, reinterpret_cast<void*>(base + offsetof(GpuInstance, scale)));
    glVertexAttribPointer(7, 4, GL_UNSIGNED_BYTE, GL_TRUE, stride, reinterpret_cast<void*>(base + offsetof(GpuInstance, tint)));
    glVertexAttribPointer(8, 4, GL_UNSIGNED_BYTE, GL_TRUE, stride, reinterpret_cast<void*>(base + offsetof(GpuInstance, light)));
    if (range.double_sided) glDisable(GL_CULL_FACE);
    glDrawElementsInstanced(GL_TRIANGLES, static_cast<GLsizei>(range.count), GL_UNSIGNED_INT,
                            reinterpret_cast<void*>(static_cast<std::uintptr_t>(range.first_index) * sizeof(std::uint32_t)),
                            d.count);
    if (range.double_sided) glEnable(GL_CULL_FACE);
    ++draw_calls;
  }

  // 3. Terrain, near to far.
  m.set_common_uniforms(m.ground, vp, eye);
  glBindVertexArray(m.static_vao);
  identity_instance();
  for (int i : m.terrain_chunks) {
    const StaticChunk& c = m.chunks[static_cast<std::size_t>(i)];
    glDrawElements(GL_TRIANGLES, static_cast<GLsizei>(c.index_count), GL_UNSIGNED_INT,
                   reinterpret_cast<void*>(static_cast<std::uintptr_t>(c.first_index) * sizeof(std::uint32_t)));
    ++draw_calls;
  }

  // 4. Sky, wherever nothing was drawn.
  glUseProgram(m.sky.id);
  const Eigen::Matrix3f eye_to_world = (T_world_cam.rotation() * Eigen::Vector3d(1, -1, -1).asDiagonal()).cast<float>();
  glUniformMatrix3fv(m.sky.eye_to_world, 1, GL_FALSE, eye_to_world.data());
  glUniform4f(m.sky.projection, static_cast<float>(P(0, 0)), static_cast<float>(P(1, 1)), static_cast<float>(P(0, 2)),
              static_cast<float>(P(1, 2)));
  const Eigen::Vector3f sun = m.env.sun_direction().cast<float>();
  glUniform3fv(m.sky.sun_dir, 1, sun.data());
  glUniform3fv(m.sky.sun_color, 1, m.sky_colors.sun_color.data());
  glUniform3fv(m.sky.zenith, 1, m.sky_colors.zenith.data());
  glUniform3fv(m.sky.fog_color, 1, m.sky_colors.horizon.data());
  glUniform1f(m.sky.cloud_cover, static_cast<float>(m.env.cloud_cover));
  glUniform2f(m.sky.cloud_offset, static_cast<float>(std::fmod(m.env.sun_azimuth_deg * 0.013, 1.0)), 0.37f);
  glUniform1f(m.sky.exposure, static_cast<float>(m.env.exposure));
  glDepthFunc(GL_LEQUAL);
  glDepthMask(GL_FALSE);
  glBindVertexArray(m.empty_vao);
  glDrawArrays(GL_TRIANGLES, 0, 3);
  ++draw_calls;
  glDepthMask(GL_TRUE);
  glBindVertexArray(0);

  stats_.draw_calls = draw_calls;
  const GLenum error = glGetError();
  if (error != GL_NO_ERROR) return make_error("synth renderer: GL error 0x{:x} while rendering", error);
  return {};
}

}  // namespace retrace::tools::synth
